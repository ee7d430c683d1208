"""reports: failure tables, plots and replay from trial logs. Reads logs through kpam2_data only and
never reruns trials. (The kpam2-report and kpam2-replay verbs are still to come.)"""
