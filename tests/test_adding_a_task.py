"""Adding a task edits no shared file (README "Adding a task"). ``tests/fixture_task/`` holds a trivial task,
"touch" (a held box brought down onto a pad), as the modules a maintainer writes, one per package:

- ``kpam2_data_tasks/touch.py``: its spec (for ``kpam2_data/tasks/``);
- ``sim_dart_tasks/touch.py``: its instances' parser and its simulated task (for ``sim_dart/tasks/``);
- ``policies_agents/kpam2_touch.py``: its ``kpam2`` agent (for ``policies/agents/``);
- ``reports_tasks/touch.py``: its replay scene (for ``reports/tasks/``);
- ``objects.yaml``: its category (``--objects``).

Each folder is put on its package's path, as if the module were in it, and the package imports every module
of its path (``kpam2_data.registry.import_submodules``), so the new task registers without any edit
elsewhere. It then records (real DART trials), reports and replays like a built-in task.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

import kpam2_data.tasks as spec_pkg
import policies.agents as agent_pkg
import reports.tasks as report_pkg
import sim_dart.tasks as sim_pkg
from kpam2_data.mcap_format import read_trial_info
from kpam2_data.registry import import_submodules

pytestmark = pytest.mark.slow
FIXTURE = Path(__file__).parent / "fixture_task"
FOLDERS = [(spec_pkg, "kpam2_data_tasks"), (sim_pkg, "sim_dart_tasks"), (agent_pkg, "policies_agents"),
           (report_pkg, "reports_tasks")]


@pytest.fixture(scope="module")
def touch_task():
    """The fixture task's modules on their packages' paths, imported; every trace of it removed after."""
    from policies.agents.base import _REGISTRY as agents
    from sim_dart.objects import PARSERS

    paths = {pkg: list(pkg.__path__) for pkg, _ in FOLDERS}
    modules = [f"{pkg.__name__}.{path.stem}" for pkg, folder in FOLDERS for path in (FIXTURE / folder).glob("*.py")]
    try:
        for pkg, folder in FOLDERS:
            pkg.__path__.append(str(FIXTURE / folder))
            import_submodules(pkg.__name__, pkg.__path__)
        yield "touch"
    finally:
        for pkg, old in paths.items():
            pkg.__path__[:] = old
        for name in modules:
            sys.modules.pop(name, None)
        spec_pkg._SPECS.pop("touch", None)
        sim_pkg._REGISTRY.pop("touch", None)
        report_pkg._REGISTRY.pop("touch", None)
        PARSERS.pop("touch", None)
        agents.get("kpam2", {}).pop("touch", None)


@pytest.fixture(scope="module")
def touch_trials(touch_task, tmp_path_factory) -> Path:
    from recorders.cli import main

    out = tmp_path_factory.mktemp("touch")
    assert main(["--task", "touch", "--category", "boxes", "--objects", str(FIXTURE / "objects.yaml"),
                 "--agent", "kpam2", "--trials", "3", "--seed", "0", "--time-limit", "10", "--workers", "1",
                 "--quiet", "--no-table", "--out", str(out)]) == 0
    return out


def test_the_new_task_registers_on_every_seam_without_a_shared_edit(touch_task):
    from kpam2_data.tasks import task_names
    from policies.agents import agent_tasks
    from reports.tasks import report_task_names
    from sim_dart.tasks import sim_task_names

    assert "touch" in task_names() and "touch" in sim_task_names() and "touch" in report_task_names()
    assert "touch" in agent_tasks("kpam2")


def test_the_new_task_records_real_trials_the_judge_passes(touch_trials):
    infos = [read_trial_info(f) for f in sorted(touch_trials.glob("*.mcap"))]
    assert len(infos) == 3 and {i.trial["task"] for i in infos} == {"touch"}
    assert all(i.status == "success" for i in infos), [(i.outcome["reason"], i.outcome["detail"]) for i in infos]
    assert all(i.message_counts["/joint_states"] > 50 for i in infos)  # a closed loop ran and was recorded


def test_the_new_task_reports_and_replays(touch_trials, tmp_path, capsys):
    from reports.cli import main as report_main
    from reports.replay import main as replay_main

    assert report_main([str(touch_trials), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "touch" in report and "boxes" in report
    trial = next(touch_trials.glob("*.mcap"))
    assert replay_main([str(trial), "--out", str(tmp_path / "touch.rrd"), "--quiet", "--fps", "5"]) == 0
    assert (tmp_path / "touch.rrd").stat().st_size > 0
