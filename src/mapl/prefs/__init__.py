"""The preference pipeline in one import. Each concept has its own package: ``mapl.trajectories`` (windows and
the buffer B), ``mapl.objectives`` (YAML objectives and prompts), ``mapl.teachers`` (LLM, rule teacher, parsing,
votes, labeler) and ``mapl.store`` (the SQLite label store).

Typical use inside a training loop (see docs/preferences.md)::

    buffer = TrajectoryBuffer(capacity=1000)
    recorder = TrajectoryRecorder(env.num_envs, buffer)        # then, after every env.step():
    recorder.add(env.state_record)

    store = LabelStore.open(RunFolder(run_dir).store)
    objectives = load_objectives()                              # velocity, stability, smoothness
    labeler = Labeler(store, RuleTeacher(), build_queries("momq", objectives))
    pairs = buffer.sample_pairs(100, rng)                       # (n, 2) trajectory ids
    store.add_trajectories(buffer.get(np.unique(pairs)))
    summary = labeler.label(store.add_pairs(pairs[:, 0], pairs[:, 1], round=it))
    data = store.preference_data([o.name for o in objectives])  # features + y per objective
"""

from mapl.objectives.prompts import PairBatch, Query, build_queries, render
from mapl.objectives.spec import Objective, load_objective_file, load_objectives
from mapl.sim.features import FEATURES, downsample
from mapl.store.label_store import LabelStore, PreferenceData
from mapl.teachers.labeler import Labeler, LabelSettings, LabelSummary
from mapl.teachers.llm import LLMConfig, LLMTeacher
from mapl.teachers.parsing import parse_reply
from mapl.teachers.rule_teacher import RuleTeacher
from mapl.teachers.teacher import Reply, Request, Teacher, TeacherError
from mapl.teachers.votes import vote
from mapl.trajectories.buffer import TrajectoryBuffer, sample_pairs
from mapl.trajectories.recorder import TrajectoryBatch, TrajectoryRecorder

__all__ = [
    "FEATURES",
    "LLMConfig",
    "LLMTeacher",
    "LabelSettings",
    "LabelStore",
    "LabelSummary",
    "Labeler",
    "Objective",
    "PairBatch",
    "PreferenceData",
    "Query",
    "Reply",
    "Request",
    "RuleTeacher",
    "Teacher",
    "TeacherError",
    "TrajectoryBatch",
    "TrajectoryBuffer",
    "TrajectoryRecorder",
    "build_queries",
    "downsample",
    "load_objective_file",
    "load_objectives",
    "parse_reply",
    "render",
    "sample_pairs",
    "vote",
]
