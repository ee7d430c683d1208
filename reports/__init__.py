"""reports: failure tables, contact metrics and plots from trial logs (``kpam2-report``). Reads logs
through kpam2_data only and never reruns trials."""
