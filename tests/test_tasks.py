"""Every registered task is whole: a spec, a simulated task, an agent of its own and its report parts
(``reports.tasks``), and the report's view of it agrees with its spec."""

from __future__ import annotations

import sys
from collections import deque

import pytest

from kpam2_data.lerobot_export import features
from kpam2_data.tasks import task_names, task_spec
from policies.agents import agent_names, agent_tasks
from reports.replay import entities
from reports.tasks import keypoint_frames, report_task, report_task_names
from sim_dart.tasks import sim_task_class, sim_task_names


@pytest.mark.parametrize("task", task_names())
def test_every_task_has_a_spec_a_simulation_an_agent_and_a_report(task):
    spec = task_spec(task)
    assert spec.name == task
    assert task in sim_task_names(), f"no simulated task '{task}' (sim_dart.tasks)"
    own = [name for name in agent_names(task) if task in agent_tasks(name)]  # lerobot serves any task
    assert own, f"no agent registered for '{task}' (policies.agents)"
    assert task in report_task_names(), f"no report task '{task}' (reports.tasks)"


@pytest.mark.parametrize("task", task_names())
def test_every_simulated_task_says_what_it_is_in_maniskills_form(task):
    """The simulated task's module docstring: the task, what is randomized, the success condition and the
    failure reasons (ManiSkill's task docstring), and every reason of the spec is named in it."""
    doc = sys.modules[sim_task_class(task).__module__].__doc__ or ""
    for heading in ("**Task**", "**Randomized**", "**Success**", "**Failures**"):
        assert heading in doc, f"{task}: the docstring lacks {heading}"
    generic = {"safety_stop", "joint_limit", "sim_fault"}  # named together as the generic guards
    missing = [r for r in task_spec(task).reasons if r not in generic and f"``{r}``" not in doc]
    assert not missing, f"{task}: the docstring names no {missing}"


@pytest.mark.parametrize("task", task_names())
def test_every_agent_declares_its_abilities_through_the_base(task):
    """The trial loop reads an agent's abilities as attributes (no probing): each agent gets them, with
    their defaults, from AgentBase."""
    from policies.agents.base import AgentBase, make_agent

    from kpam2_data.agent_spec import CHECKPOINT_AGENTS

    category = {"peg_hole": "printed", "wiping": "erasers", "place": "mugs"}[task]
    # an agent made from a checkpoint (lerobot:, handover:) is checked where one is trained (test_corrective)
    for name in (n for n in agent_names(task) if task in agent_tasks(n) and n not in CHECKPOINT_AGENTS):
        agent = make_agent(name, {}, task, category)
        assert isinstance(agent, AgentBase), f"{name} for {task} is not an AgentBase"
        assert agent.rate_hz > 0 and agent.config_dict()
        assert isinstance(agent.needs_cloud, bool) and isinstance(agent.needs_table_cloud, bool)
        fitted = agent.fitted_frames()
        assert fitted is None or isinstance(fitted, dict)


@pytest.mark.parametrize("task", report_task_names())
def test_report_parts_follow_the_spec(task):
    spec, parts = task_spec(task), report_task(task)
    frames = keypoint_frames(spec)
    for kp in spec.tool_keypoints:
        assert frames[f"world/robot/panda_hand/{kp}_perceived"] == ("panda_hand", f"{kp}_perceived")
    for kp in spec.target_keypoints:
        assert frames[f"world/{kp}"] == ("world", kp)
    paths = entities(task)
    assert len(set(paths)) == len(paths) and set(parts.scene_paths) | set(parts.series_paths) <= set(paths)
    assert parts.contact_title and (parts.curve is None or parts.curve.key)
    f = features(spec)
    assert f["observation.state"]["names"] == list(spec.pose_names)
    assert f["action"]["names"] == list(spec.learned_action_names)
    assert spec.learned_action_names[-1:] == (("release",) if spec.releases else spec.action_names[-1:])
    assert f["observation.state"]["shape"][0] + f["observation.environment_state"]["shape"][0] == len(spec.state_names)


def test_wiping_exports_twist_then_wrench():
    names = features(task_spec("wiping"))["action"]["names"]
    assert len(names) == 12 and names[0] == "twist.vx" and names[6] == "wrench_cmd.fx"


def _peg_hole_end(depths: list[tuple[float, float]]) -> tuple[str, str]:
    """The peg-hole judge's verdict at the end of a trial whose ticks left ``depths`` (time, depth)."""
    from sim_dart.tasks import Evaluation, make_sim_task

    task = make_sim_task("peg_hole")
    task._depths = deque()
    for t, d in depths:
        task._note_depth(t, d)  # as evaluate does each tick
    return task.end(None, Evaluation(depths[-1][1]), False, 40.0)


def test_a_peg_still_going_in_when_time_runs_out_is_no_jam():
    """Seen in printed trials: 4 of 5 'jammed' failures were descending at 3 mm/s, 0.4-3 mm short."""
    going = [(39.0 + 0.01 * i, 0.024 + 0.00003 * i) for i in range(101)]  # 3 mm/s to 27 mm
    reason, detail = _peg_hole_end(going)
    assert reason == "timeout" and "27.0 mm deep, 3.0 mm deeper" in detail
    stuck = [(39.0 + 0.01 * i, 0.0243 + 0.000002 * i) for i in range(101)]  # 0.2 mm in its last second
    assert _peg_hole_end(stuck) == ("jammed", "stuck 24.5 mm deep")
    assert _peg_hole_end([(40.0, 0.001)])[0] == "timeout"  # not in the hole: a plain timeout


def test_every_registry_refuses_a_second_entry_under_a_taken_name():
    from dataclasses import replace

    from kpam2_data.registry import RegistryError
    from kpam2_data.tasks import register_task_spec
    from kpam2_data.trial_metrics import register_task_metrics
    from policies.agents.base import register_agent
    from reports.tasks import ReportTask, register_report_task
    from sim_dart.objects import register_category_parser
    from sim_dart.tasks import SimTask, register_sim_task

    def another(*args):  # an entry defined here, not where the built-in one was
        return None

    class AnotherSim(SimTask):
        pass

    class AnotherReport(ReportTask):
        pass

    spec = task_spec("wiping")
    attempts = [
        (lambda: register_task_spec(replace(spec, truth_names=())), "task spec 'wiping'"),  # a value: no origin
        (lambda: register_task_metrics("wiping")(another), "metrics of task 'wiping'"),
        (lambda: register_category_parser("peg_hole")(another), "category parser of task 'peg_hole'"),
        (lambda: register_sim_task("place")(AnotherSim), "simulated task 'place'"),
        (lambda: register_agent("kpam2", dict, tasks=("peg_hole",))(another), "agent 'kpam2' for task 'peg_hole'"),
        (lambda: register_report_task("peg_hole")(AnotherReport), "report task 'peg_hole'"),
    ]
    for attempt, what in attempts:
        how = "with two different kpam2_data.tasks.TaskSpec values" if what.startswith("task spec") else \
            "by .+ and by .*test_tasks"
        with pytest.raises(RegistryError, match=f"{what} is registered twice: {how}"):
            attempt()
    assert register_task_spec(spec) is spec  # the same entry again is no conflict
    assert task_spec("wiping") is spec and report_task("peg_hole").__class__.__name__ != "AnotherReport"
    assert "AnotherSim" not in str([sim_task_class(n) for n in sim_task_names()])


def test_a_task_module_dropped_into_the_package_registers_itself(tmp_path, monkeypatch):
    """Adding a task is adding its modules: each package imports every module of its ``tasks`` folder
    (``kpam2_data.registry.import_submodules``), so no shared list names the new one."""
    import kpam2_data.tasks as tasks
    from kpam2_data.registry import import_submodules

    (tmp_path / "zz_fixture_task.py").write_text(
        "from dataclasses import replace\n"
        "from kpam2_data.tasks import register_task_spec, task_spec\n"
        "register_task_spec(replace(task_spec('wiping'), name='zz_fixture_task'))\n")
    monkeypatch.setattr(tasks, "__path__", [*tasks.__path__, str(tmp_path)])
    monkeypatch.delitem(tasks._SPECS, "zz_fixture_task", raising=False)
    monkeypatch.delitem(sys.modules, "kpam2_data.tasks.zz_fixture_task", raising=False)
    try:
        assert "zz_fixture_task" in import_submodules(tasks.__name__, tasks.__path__)
        assert "zz_fixture_task" in task_names() and task_spec("zz_fixture_task").name == "zz_fixture_task"
    finally:
        tasks._SPECS.pop("zz_fixture_task", None)
        sys.modules.pop("kpam2_data.tasks.zz_fixture_task", None)
