"""``hexfault eval``: score the decisions in an MCAP recording against simulator ground truth.

The recorder keeps the exact msgpack bytes of every key (``hexfault/<robot>/fault`` decisions
and ``hexfault/<robot>/truth`` ground truth). This module reads them back, pairs every decision
with the ground-truth label in force at the decision's *source* time ``t`` (s), and reports:

- accuracy: share of decisions whose label equals the true label (19 classes);
- binary detection: sensitivity (faulty samples flagged as a fault) and specificity (healthy
  samples flagged healthy);
- time to detect: from fault onset (s, source time) to the first decision naming the right
  joint, per fault episode; also the time to the first alarm of any joint;
- false alarms per hour of healthy walking: an *alarm episode* is a maximal run of consecutive
  decisions with ``fault: true`` while the truth is healthy; the rate is episodes divided by the
  healthy time covered by decisions (gaps longer than ``max_gap_s`` are not counted as covered);
- the latched fault state (``hexfault/<robot>/status``), per fault episode: the first
  declaration after the onset (``right`` joint, ``wrong`` joint, ``unknown`` fault, or
  ``never``) and the time from onset to it; declarations while the truth was healthy are
  false declarations, reported per hour of healthy time, with the ``suspect`` episodes.

Several runs of the pipeline in one folder (``seq`` and the robot clock start again at 0 each
time) are told apart and scored one by one, then summed: see :func:`split_sessions`.

Nothing here reads the live system: it is a pure function of the recording, so a replayed
recording and the live one can be compared number for number.
"""

from __future__ import annotations

import argparse
import bisect
import json
import logging
import math
import os
import statistics
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from hexfault.argtypes import positive_seconds
from hexfault.errors import DataFormatError, PayloadError
from hexfault.runtime import recording

log = logging.getLogger("hexfault.eval")

#: Decisions further apart than this (s, source time) leave the gap uncovered in healthy time.
DEFAULT_MAX_GAP_S = 1.0

#: How far (s, robot clock) a robot's time may step back from one file to the next, in the
#: wall-clock order of the messages, within one run. Reordered samples step back by ms; a new
#: run of the pipeline starts its clock again near 0, i.e. by the length of the earlier run.
SESSION_BACKSTEP_S = 0.5


@dataclass(frozen=True, slots=True)
class DecisionRow:
    """The fields of one recorded decision that scoring needs (times in s)."""

    robot: str
    t: float
    seq: int
    label: int
    fault: bool
    stage: int
    degraded: bool


@dataclass(frozen=True, slots=True)
class TruthRow:
    """One ground-truth record: the true label from source time ``t`` (s) on."""

    robot: str
    t: float
    label: int
    fault_mode: str
    onset: float | None


@dataclass(frozen=True, slots=True)
class StatusRow:
    """One recorded fault-state change (times in s, robot clock)."""

    robot: str
    t: float
    state: str
    joint: int
    declared_t: float


@dataclass
class RobotScore:
    """Scores of one robot (times in s)."""

    robot: str
    decisions: int = 0
    matched: int = 0
    correct: int = 0
    accuracy: float = float("nan")
    healthy_decisions: int = 0
    healthy_correct: int = 0
    specificity: float = float("nan")
    faulty_decisions: int = 0
    faulty_flagged: int = 0
    sensitivity: float = float("nan")
    stage2_decisions: int = 0
    degraded_decisions: int = 0
    healthy_time_s: float = 0.0
    false_alarm_episodes: int = 0
    false_alarms_per_hour: float = float("nan")
    onsets: list[dict[str, Any]] = field(default_factory=list)
    #: Coverage: stretches of source time with no decision longer than the gap threshold
    #: (``max(DEFAULT_MAX_GAP_S, 10 x the median interval)``), their total and longest, s;
    #: and feature sequence numbers never decided (``seq`` runs, a restart starts a new run).
    coverage_gaps: int = 0
    gap_s: float = 0.0
    longest_gap_s: float = 0.0
    missing_seq: int = 0
    status_changes: int = 0
    false_declarations: int = 0
    suspect_episodes: int = 0


@dataclass
class EvalReport:
    """Scores over all robots, plus the per-robot breakdown."""

    files: list[str]
    robots: list[RobotScore]
    decisions: int
    matched: int
    accuracy: float
    specificity: float
    sensitivity: float
    false_alarm_episodes: int
    healthy_time_s: float
    false_alarms_per_hour: float
    time_to_detect_s: list[float]
    median_time_to_detect_s: float
    undetected_faults: int
    bad_payloads: int
    truth_records: int
    #: Payloads on our topics that are not what the topic carries, per topic
    #: (``r1/fault``, ``health``...), counted on every topic of the recording.
    bad_payloads_by_topic: dict[str, int] = field(default_factory=dict)
    #: What the recorder(s) refused to record, by reason (from their last health).
    recorder_rejected: dict[str, int] = field(default_factory=dict)
    unreadable: recording.ReadTotals = field(default_factory=recording.ReadTotals)
    status_changes: int = 0
    declarations: dict[str, int] = field(default_factory=dict)
    median_time_to_declare_s: float = float("nan")
    false_declarations: int = 0
    false_declarations_per_hour: float = float("nan")
    #: The files of each run found in the recording (one list per run, in time order); each
    #: run was scored on its own and the figures summed (see :func:`split_sessions`).
    sessions: list[list[str]] = field(default_factory=list)
    #: Files that could not be read completely (damaged or truncated).
    unreadable_files: list[str] = field(default_factory=list)
    #: What the figures may get wrong (mixed runs inside one file, the same decisions twice).
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON-ready dict; NaN becomes ``None`` so the output is strict JSON."""
        return _nan_to_none(asdict(self))


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


def _ratio(num: int, den: int) -> float:
    return num / den if den else float("nan")


def mcap_files(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Expand directories into their ``*.mcap`` files (sorted); keep files as given."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.rglob("*.mcap"))
            if not found:
                raise DataFormatError(f"{p}: no .mcap files in this directory")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise DataFormatError(f"{p}: no such file or directory")
    return out


def iter_raw(
    path: Path, stats: recording.ReadTotals | None = None
) -> Iterator[tuple[str, str, bytes]]:
    """Yield ``(topic, message_encoding, data)`` of every readable message in one MCAP file.

    Reads with the robust recording reader (:func:`hexfault.runtime.recording.iter_file`): a
    file whose writer died gives every complete chunk, a damaged chunk is skipped (warning
    naming file, byte offset and chunk) and the chunks after it are still read. A missing,
    empty or non-MCAP file raises :class:`DataFormatError`. Losses are added to ``stats``.
    """
    result = recording.StreamResult()
    for _schema, channel, message in recording.iter_file(path, result):
        yield channel.topic, channel.message_encoding, message.data
    if stats is not None:
        stats.add(result)


def _topic_kind(topic: str) -> tuple[str, str] | None:
    """``hexfault/<robot>/fault`` -> ``(robot, "fault")``; other topics -> None."""
    parts = topic.split("/")
    if len(parts) == 3 and parts[0] == "hexfault" and parts[2] in ("fault", "truth", "status"):
        return parts[1], parts[2]
    return None


def _check_topic(topic: str, data: bytes, bad: dict[str, int],
                 recorders: dict[str, dict[str, int]]) -> None:
    """Count a payload that is not what its topic carries (every topic, not only fault and
    truth); keep the last counters of every recorder's health."""
    from hexfault.runtime import limits

    name = limits.topic_of(topic)
    if name not in limits.TOPIC_CLASSES:
        return
    msg, reason = limits.check_payload(topic, "", data)
    if reason is not None:
        label = "health" if name == "health" else "/".join(topic.split("/")[1:])
        bad[label] = bad.get(label, 0) + 1
        return
    if name == "health" and getattr(msg, "service", None) == "recorder":
        recorders[topic] = dict(msg.counters)  # type: ignore[union-attr]


def coverage(decisions: Sequence[DecisionRow]) -> tuple[int, float, float, int]:
    """``(gaps, gap_s, longest_gap_s, missing_seq)`` of one robot's decisions (sorted by t)."""
    ts = [d.t for d in decisions]
    dts = [b - a for a, b in zip(ts, ts[1:], strict=False) if b > a]
    gaps: list[float] = []
    if dts:
        limit = max(DEFAULT_MAX_GAP_S, 10 * statistics.median(dts))
        gaps = [dt for dt in dts if dt > limit]
    # A decision's seq is its vector's sample number: vectors come every ~stride samples.
    missing = 0
    seqs = sorted({d.seq for d in decisions})
    steps = [b - a for a, b in zip(seqs, seqs[1:], strict=False) if b > a]
    if steps:
        stride = statistics.median(steps)
        for step in steps:
            if 1.5 * stride < step < 10_000:  # a larger jump is another run, not a loss
                missing += round(step / stride) - 1
    return len(gaps), float(sum(gaps)), float(max(gaps, default=0.0)), missing


@dataclass
class FileRecords:
    """What one MCAP file holds for scoring, per robot, and the robot clock of each series.

    ``clocks[(robot, kind)]`` is ``(wall_ns, t)`` per message: ``t`` the robot clock (s) and
    ``wall_ns`` a wall clock that follows it within one run. For decisions that is their
    ``t_ingest_ns`` (kept by a decision recovered late from stage 1's cache, so a recovered
    decision is in its place), for fault states ``t_pub_ns``, for ground truth the recorder's
    receive time. ``first_log_ns``: earliest receive time in the file (-1: no message).
    """

    path: Path
    decisions: dict[str, list[DecisionRow]] = field(default_factory=dict)
    truths: dict[str, list[TruthRow]] = field(default_factory=dict)
    statuses: dict[str, list[StatusRow]] = field(default_factory=dict)
    bad: int = 0
    clocks: dict[tuple[str, str], list[tuple[int, float]]] = field(default_factory=dict)
    decision_ids: set[tuple[str, int, float, int]] = field(default_factory=set)
    first_log_ns: int = -1
    result: recording.StreamResult = field(default_factory=recording.StreamResult)


def load_file(
    path: Path, bad_by_topic: dict[str, int] | None = None,
    recorders: dict[str, dict[str, int]] | None = None,
) -> FileRecords:
    """Decisions, truth and fault-state changes of one file (see :class:`FileRecords`); bad
    payloads of every topic are counted into ``bad_by_topic`` and the recorders' last health
    counters kept in ``recorders``; what could not be read is in ``.result``."""
    from hexfault.runtime.messages import Decision, Status, Truth

    fr = FileRecords(path)
    for _schema, channel, message in recording.iter_file(path, fr.result):
        topic, encoding, data = channel.topic, channel.message_encoding, message.data
        if fr.first_log_ns < 0 or message.log_time < fr.first_log_ns:
            fr.first_log_ns = message.log_time
        if encoding != "json" and bad_by_topic is not None:
            _check_topic(topic, data, bad_by_topic, recorders if recorders is not None else {})
        kind = _topic_kind(topic)
        # The recorder also writes a JSON copy of some channels for Foxglove: score only the
        # exact msgpack bytes so nothing is counted twice.
        if kind is None or encoding != "msgpack":
            continue
        robot, what = kind
        try:
            if what == "status":
                st = Status.from_bytes(data)
                if st.t >= 0:  # -1.0: no decision yet, no robot time to order by
                    fr.clocks.setdefault((st.robot, what), []).append((st.t_pub_ns, st.t))
                if st.change:
                    fr.statuses.setdefault(st.robot, []).append(
                        StatusRow(st.robot, float(st.t), st.state, int(st.joint),
                                  float(st.declared_t)))
            elif what == "fault":
                d = Decision.from_bytes(data)
                fr.decisions.setdefault(d.robot, []).append(
                    DecisionRow(
                        d.robot, float(d.t), int(d.seq), int(d.label), bool(d.fault),
                        int(d.stage), bool(d.degraded),
                    )
                )
                fr.clocks.setdefault((d.robot, what), []).append((d.t_ingest_ns, float(d.t)))
                fr.decision_ids.add((d.robot, int(d.seq), float(d.t), int(d.t_ingest_ns)))
            else:
                tr = Truth.from_bytes(data)
                fr.truths.setdefault(tr.robot, []).append(
                    TruthRow(tr.robot, float(tr.t), int(tr.label), str(tr.fault_mode),
                             None if tr.onset is None else float(tr.onset))
                )
                fr.clocks.setdefault((tr.robot, what), []).append((message.log_time, tr.t))
        except PayloadError as exc:
            fr.bad += 1
            log.warning("%s on %s: bad payload: %s", path.name, topic, exc)
    for pts in fr.clocks.values():
        pts.sort()
    return fr


def _merge(files: Sequence[FileRecords]) -> tuple[
        dict[str, list[DecisionRow]], dict[str, list[TruthRow]], dict[str, list[StatusRow]]]:
    """The decisions, truth and fault states of ``files`` together, each sorted by time."""
    decisions: dict[str, list[DecisionRow]] = {}
    truths: dict[str, list[TruthRow]] = {}
    statuses: dict[str, list[StatusRow]] = {}
    for fr in files:
        for src, dst in ((fr.decisions, decisions), (fr.truths, truths),
                         (fr.statuses, statuses)):
            for robot, rows in src.items():
                dst.setdefault(robot, []).extend(rows)  # type: ignore[arg-type]
    for drows in decisions.values():
        drows.sort(key=lambda r: (r.t, r.seq))
    for trows in truths.values():
        trows.sort(key=lambda r: r.t)
    for srows in statuses.values():
        srows.sort(key=lambda r: r.t)
    return decisions, truths, statuses


def load_records(
    paths: Iterable[Path], stats: recording.ReadTotals | None = None,
    statuses: dict[str, list[StatusRow]] | None = None,
    bad_by_topic: dict[str, int] | None = None,
    recorders: dict[str, dict[str, int]] | None = None,
) -> tuple[dict[str, list[DecisionRow]], dict[str, list[TruthRow]], int]:
    """Decisions and truth per robot from the msgpack channels of all ``paths`` together, plus
    the bad-payload count; what could not be read is added to ``stats``, fault-state changes
    to ``statuses``; bad payloads of every topic are counted into ``bad_by_topic`` and the
    recorders' last health counters kept in ``recorders``. Does not tell runs apart (see
    :func:`split_sessions`)."""
    files = [load_file(p, bad_by_topic, recorders) for p in paths]
    if stats is not None:
        for fr in files:
            stats.add(fr.result)
    decisions, truths, st = _merge(files)
    if statuses is not None:
        for robot, rows in st.items():
            statuses.setdefault(robot, []).extend(rows)
            statuses[robot].sort(key=lambda r: r.t)
    return decisions, truths, sum(fr.bad for fr in files)


def _steps_back(fr: FileRecords, latest: dict[tuple[str, str], tuple[int, float]]) -> str | None:
    """Why ``fr`` is not the continuation of the run whose latest ``(wall_ns, t)`` per series
    is ``latest`` (None if it is): a series whose robot clock, after that wall-clock time, is
    more than :data:`SESSION_BACKSTEP_S` behind it."""
    for series, pts in fr.clocks.items():
        if series not in latest:
            continue
        wall, t = latest[series]
        later = [x for w, x in pts if w > wall]
        if later and min(later) < t - SESSION_BACKSTEP_S:
            return (f"robot {series[0]}'s clock ({series[1]}) goes back from {t:.1f} s "
                    f"to {min(later):.1f} s")
    return None


def split_sessions(files: Sequence[FileRecords]) -> list[list[FileRecords]]:
    """Group ``files`` into runs of the pipeline, each in time order.

    Files are taken in the order of their first receive time. Within one run a robot's clock
    only moves forward with the wall clock (see :class:`FileRecords` for which wall clock; a
    recording split by ``--max-bytes``/``--max-seconds`` continues it file after file, and a
    decision recovered late keeps its place). A file whose robot clock goes back by more than
    :data:`SESSION_BACKSTEP_S` after the latest message of the run so far starts a new run:
    the pipeline was started again (``seq`` and ``t`` start again at 0).
    """
    runs: list[list[FileRecords]] = []
    latest: dict[tuple[str, str], tuple[int, float]] = {}
    for fr in sorted(files, key=lambda f: (f.first_log_ns, str(f.path))):
        why = _steps_back(fr, latest) if runs else None
        if not runs or why is not None:
            if why is not None:
                log.info("%s starts another run: %s", fr.path, why)
            runs.append([])
            latest = {}
        runs[-1].append(fr)
        for series, pts in fr.clocks.items():
            if pts and (series not in latest or pts[-1][0] > latest[series][0]):
                latest[series] = pts[-1]
    return runs


def _file_warnings(files: Sequence[FileRecords]) -> list[str]:
    """What session splitting cannot fix: one file holding two runs of a robot, and the same
    decisions in two files (a copied file, or two recorders on one run)."""
    out = []
    for fr in files:
        for (robot, kind), pts in sorted(fr.clocks.items()):
            if kind != "truth" and kind != "fault":
                continue
            back = max((a[1] - b[1] for a, b in zip(pts, pts[1:], strict=False)), default=0.0)
            if back > SESSION_BACKSTEP_S:
                out.append(f"{fr.path} holds more than one run of robot {robot} (its clock "
                           f"goes back by {back:.1f} s): the figures mix those runs")
                break
    for i, a in enumerate(files):
        for b in files[i + 1:]:
            common = len(a.decision_ids & b.decision_ids)
            if common:
                out.append(f"{a.path} and {b.path} hold the same {common} decision(s) (a "
                           "copied file, or two recorders on one run): they count twice")
    return out


_DECLARED = ("fault", "unknown-fault")


def score_status(s: RobotScore, status: Sequence[StatusRow], truth: Sequence[TruthRow]) -> None:
    """Add the fault-state episode metrics of one robot to ``s`` (see the module docstring)."""
    truth_t = [tr.t for tr in truth]
    s.status_changes = len(status)
    prev = "ok"
    for row in status:
        if row.state == "suspect" and prev != "suspect":
            s.suspect_episodes += 1
        if row.state in _DECLARED and prev not in _DECLARED:
            i = bisect.bisect_right(truth_t, row.t) - 1
            if i >= 0 and truth[i].label == -1:
                s.false_declarations += 1
        if row.state != "stale":
            prev = row.state
    for ep in s.onsets:
        onset = ep["onset_s"]
        first = next((r for r in status if r.state in _DECLARED and r.t >= onset), None)
        if first is None:
            ep["declared"] = "never"
            ep["time_to_declare_s"] = None
            continue
        if first.state == "unknown-fault":
            ep["declared"] = "unknown"
        else:
            ep["declared"] = "right" if first.joint == ep["joint"] else "wrong"
        ep["declared_joint"] = first.joint
        ep["time_to_declare_s"] = first.t - onset


def score_robot(
    robot: str,
    decisions: Sequence[DecisionRow],
    truth: Sequence[TruthRow],
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> RobotScore:
    """Score one robot's decisions (sorted by ``t``) against its truth records (sorted)."""
    s = RobotScore(robot=robot, decisions=len(decisions))
    truth_t = [tr.t for tr in truth]
    in_alarm = False
    prev_healthy_t: float | None = None
    for d in decisions:
        s.stage2_decisions += d.stage == 2
        s.degraded_decisions += d.degraded
        i = bisect.bisect_right(truth_t, d.t) - 1
        if i < 0:
            # Before the first truth record: no label to compare with.
            prev_healthy_t = None
            continue
        true_label = truth[i].label
        s.matched += 1
        s.correct += d.label == true_label
        if true_label == -1:
            s.healthy_decisions += 1
            s.healthy_correct += not d.fault
            if prev_healthy_t is not None and d.t - prev_healthy_t <= max_gap_s:
                s.healthy_time_s += d.t - prev_healthy_t
            prev_healthy_t = d.t
            if d.fault and not in_alarm:
                s.false_alarm_episodes += 1
            in_alarm = d.fault
        else:
            s.faulty_decisions += 1
            s.faulty_flagged += d.fault
            prev_healthy_t = None
            in_alarm = False
    s.accuracy = _ratio(s.correct, s.matched)
    s.specificity = _ratio(s.healthy_correct, s.healthy_decisions)
    s.sensitivity = _ratio(s.faulty_flagged, s.faulty_decisions)
    hours = s.healthy_time_s / 3600.0
    s.false_alarms_per_hour = s.false_alarm_episodes / hours if hours > 0 else float("nan")

    # Fault episodes: every change of the true label to a joint; onset from the record if given.
    prev_label = -1
    for k, tr in enumerate(truth):
        if tr.label != -1 and tr.label != prev_label:
            onset = tr.onset if tr.onset is not None else tr.t
            end = next((x.t for x in truth[k + 1:] if x.label != tr.label), math.inf)
            in_episode = [d for d in decisions if onset <= d.t < end]
            first_correct = next((d.t for d in in_episode if d.label == tr.label), None)
            first_alarm = next((d.t for d in in_episode if d.fault), None)
            s.onsets.append(
                {
                    "joint": tr.label,
                    "fault_mode": tr.fault_mode,
                    "onset_s": onset,
                    "decisions_after_onset": len(in_episode),
                    "time_to_detect_s": None if first_correct is None else first_correct - onset,
                    "time_to_first_alarm_s": None if first_alarm is None else first_alarm - onset,
                }
            )
        prev_label = tr.label
    return s


def _score_run(files: Sequence[FileRecords], max_gap_s: float) -> dict[str, RobotScore]:
    """Score every robot of one run (the files of :func:`split_sessions`' one group)."""
    decisions, truths, statuses = _merge(files)
    out = {}
    for robot in sorted(decisions):
        score = score_robot(robot, decisions[robot], truths.get(robot, []), max_gap_s)
        (score.coverage_gaps, score.gap_s, score.longest_gap_s,
         score.missing_seq) = coverage(decisions[robot])
        if robot in statuses:
            score_status(score, statuses[robot], truths.get(robot, []))
        out[robot] = score
    return out


def _sum_scores(parts: Sequence[tuple[int, RobotScore]], label_runs: bool) -> RobotScore:
    """One robot's scores over several runs ``(run number, score)``: counts and times added,
    ratios recomputed; with ``label_runs`` each fault episode names its run (``session``,
    from 1)."""
    if len(parts) == 1 and not label_runs:
        return parts[0][1]
    s = RobotScore(robot=parts[0][1].robot)
    for f in fields(RobotScore):
        if f.type in ("int", int):
            setattr(s, f.name, sum(getattr(p, f.name) for _, p in parts))
    s.healthy_time_s = sum(p.healthy_time_s for _, p in parts)
    s.gap_s = sum(p.gap_s for _, p in parts)
    s.longest_gap_s = max(p.longest_gap_s for _, p in parts)
    s.onsets = [{**o, "session": run + 1} if label_runs else o
                for run, p in parts for o in p.onsets]
    s.accuracy = _ratio(s.correct, s.matched)
    s.specificity = _ratio(s.healthy_correct, s.healthy_decisions)
    s.sensitivity = _ratio(s.faulty_flagged, s.faulty_decisions)
    hours = s.healthy_time_s / 3600.0
    s.false_alarms_per_hour = s.false_alarm_episodes / hours if hours > 0 else float("nan")
    return s


def evaluate(
    paths: Sequence[str | os.PathLike[str]], max_gap_s: float = DEFAULT_MAX_GAP_S
) -> EvalReport:
    """Score every robot found in the recording(s) at ``paths`` (files or directories).

    Each run of the pipeline found in them (:func:`split_sessions`) is scored on its own and
    the figures summed, so two runs in one folder are not read as one interleaved run."""
    if max_gap_s <= 0:
        raise ValueError(f"max_gap_s must be > 0 s, not {max_gap_s}")
    files = mcap_files(paths)
    stats = recording.ReadTotals()
    by_topic: dict[str, int] = {}
    recorders: dict[str, dict[str, int]] = {}
    loaded = [load_file(f, by_topic, recorders) for f in files]
    for fr in loaded:
        stats.add(fr.result)
    bad = sum(fr.bad for fr in loaded)
    bad_by_topic = dict(sorted(by_topic.items()))
    rejected: dict[str, int] = {}
    for counters in recorders.values():
        for k, v in counters.items():
            if k.startswith("rejected_") and v:
                rejected[k[len("rejected_"):]] = rejected.get(k[len("rejected_"):], 0) + v
    if not any(fr.decisions for fr in loaded):
        lost = stats.describe()
        raise DataFormatError(
            f"{', '.join(map(str, files))}: no decisions (hexfault/<robot>/fault) recorded"
            + (f"; unreadable: {lost}" if lost else "")
        )
    runs = split_sessions(loaded)
    warnings = _file_warnings(loaded)
    if len(runs) > 1:
        log.warning("%d separate runs of the pipeline in these files (a robot clock starts "
                    "again): each is scored on its own and the figures summed", len(runs))
    for w in warnings:
        log.warning("%s", w)
    per_robot: dict[str, list[tuple[int, RobotScore]]] = {}
    for k, run in enumerate(runs):
        for robot, score in _score_run(run, max_gap_s).items():
            per_robot.setdefault(robot, []).append((k, score))
    truth_robots = {r for fr in loaded for r in fr.truths}
    robots = []
    for robot in sorted(per_robot):
        if robot not in truth_robots:
            log.warning("robot %s: decisions but no ground truth (hexfault/%s/truth)", robot, robot)
        robots.append(_sum_scores(per_robot[robot], label_runs=len(runs) > 1))
    matched = sum(r.matched for r in robots)
    declared: dict[str, int] = {}
    ttdecl = []
    for r in robots:
        for o in r.onsets:
            if "declared" in o:
                declared[o["declared"]] = declared.get(o["declared"], 0) + 1
                if o["declared"] == "right":
                    ttdecl.append(o["time_to_declare_s"])
    false_decl = sum(r.false_declarations for r in robots)
    ttd = [o["time_to_detect_s"] for r in robots for o in r.onsets]
    detected = [x for x in ttd if x is not None]
    healthy_s = sum(r.healthy_time_s for r in robots)
    episodes = sum(r.false_alarm_episodes for r in robots)
    if matched == 0:
        log.warning("no decision could be paired with ground truth")
    return EvalReport(
        files=[str(f) for f in files],
        robots=robots,
        decisions=sum(r.decisions for r in robots),
        matched=matched,
        accuracy=_ratio(sum(r.correct for r in robots), matched),
        specificity=_ratio(
            sum(r.healthy_correct for r in robots), sum(r.healthy_decisions for r in robots)
        ),
        sensitivity=_ratio(
            sum(r.faulty_flagged for r in robots), sum(r.faulty_decisions for r in robots)
        ),
        false_alarm_episodes=episodes,
        healthy_time_s=healthy_s,
        false_alarms_per_hour=episodes / (healthy_s / 3600.0) if healthy_s > 0 else float("nan"),
        time_to_detect_s=detected,
        median_time_to_detect_s=statistics.median(detected) if detected else float("nan"),
        undetected_faults=len(ttd) - len(detected),
        bad_payloads=max(bad, sum(bad_by_topic.values())),
        truth_records=sum(len(v) for fr in loaded for v in fr.truths.values()),
        bad_payloads_by_topic=bad_by_topic,
        recorder_rejected=rejected,
        unreadable=stats,
        status_changes=sum(r.status_changes for r in robots),
        declarations=declared,
        median_time_to_declare_s=statistics.median(ttdecl) if ttdecl else float("nan"),
        false_declarations=false_decl,
        false_declarations_per_hour=(false_decl / (healthy_s / 3600.0) if healthy_s > 0
                                     else float("nan")),
        sessions=[[str(fr.path) for fr in run] for run in runs],
        unreadable_files=[str(fr.path) for fr in loaded
                          if fr.result.damaged or fr.result.truncated],
        warnings=warnings,
    )


def _fmt(x: float | None, spec: str = ".3f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def format_report(rep: EvalReport) -> str:
    """A short human-readable table of :class:`EvalReport`."""
    lines = [
        f"{'robot':<12} {'decisions':>9} {'accuracy':>8} {'sens':>6} {'spec':>6} "
        f"{'stage2':>6} {'degraded':>8} {'FA/h':>7}  time to detect (s)",
    ]
    for r in rep.robots:
        ttd = ", ".join(
            f"j{o['joint']}:{_fmt(o['time_to_detect_s'], '.2f')}" for o in r.onsets
        ) or "-"
        lines.append(
            f"{r.robot:<12} {r.decisions:>9} {_fmt(r.accuracy):>8} {_fmt(r.sensitivity, '.2f'):>6} "
            f"{_fmt(r.specificity, '.2f'):>6} {r.stage2_decisions:>6} {r.degraded_decisions:>8} "
            f"{_fmt(r.false_alarms_per_hour, '.1f'):>7}  {ttd}"
        )
    lines.append(
        f"all: {rep.decisions} decisions ({rep.matched} with truth), accuracy "
        f"{_fmt(rep.accuracy)}, sensitivity {_fmt(rep.sensitivity)}, specificity "
        f"{_fmt(rep.specificity)}, {rep.false_alarm_episodes} false alarm(s) in "
        f"{rep.healthy_time_s:.1f} s healthy ({_fmt(rep.false_alarms_per_hour, '.1f')}/h), "
        f"median time to detect {_fmt(rep.median_time_to_detect_s, '.2f')} s, "
        f"{rep.undetected_faults} fault(s) never named, {rep.bad_payloads} bad payload(s)"
    )
    if rep.status_changes:
        decl = ", ".join(f"{v} {k}" for k, v in sorted(rep.declarations.items())) or "none"
        lines.append(
            f"fault state: {rep.status_changes} change(s); fault episodes declared: {decl}; "
            f"median time to declare {_fmt(rep.median_time_to_declare_s, '.2f')} s; "
            f"{rep.false_declarations} false declaration(s) "
            f"({_fmt(rep.false_declarations_per_hour, '.1f')}/h of healthy time)"
        )
    for r in rep.robots:
        if r.coverage_gaps or r.missing_seq:
            lines.append(f"coverage {r.robot}: {r.coverage_gaps} gap(s) without decisions, "
                         f"{r.gap_s:.1f} s in all, longest {r.longest_gap_s:.1f} s; "
                         f"{r.missing_seq} feature vector(s) never decided")
    if rep.bad_payloads_by_topic:
        lines.append("bad payloads by topic: " + ", ".join(
            f"{t} {n}" for t, n in rep.bad_payloads_by_topic.items()))
    if rep.recorder_rejected:
        lines.append("not recorded (refused by the recorder): " + ", ".join(
            f"{n} {reason}" for reason, n in sorted(rep.recorder_rejected.items())))
    unfinished = rep.unreadable.describe_unfinished()
    if unfinished:
        lines.append(f"note: {unfinished}")
    lost = rep.unreadable.describe()
    if lost:
        lines.append(f"UNREADABLE: {lost}; {len(rep.unreadable_files)} of {len(rep.files)} "
                     "file(s) not read completely; the scores cover only the readable messages")
    if len(rep.sessions) > 1:
        runs = "; ".join(f"run {k + 1}: " + ", ".join(Path(f).name for f in run)
                         for k, run in enumerate(rep.sessions))
        lines.append(f"sessions: {len(rep.sessions)} separate runs of the pipeline (a robot "
                     f"clock starts again), each scored on its own and summed: {runs}")
    lines.extend(f"WARNING: {w}" for w in rep.warnings)
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``hexfault eval``."""
    parser.add_argument(
        "logs", nargs="+", metavar="LOG",
        help="MCAP file(s) or folder(s) written by the recorder. A damaged chunk is skipped with "
        "a warning and counted (UNREADABLE line, 'unreadable' in the JSON); a file that is not "
        "MCAP or is empty is an error (exit 2)",
    )
    parser.add_argument(
        "--json", metavar="FILE", default=None,
        help="also write the full report as JSON to FILE ('-' for stdout, then no table)",
    )
    parser.add_argument(
        "--max-gap", type=positive_seconds, default=DEFAULT_MAX_GAP_S, metavar="S",
        help="decision gaps longer than S seconds (source time, > 0) do not count as healthy "
        f"time (default {DEFAULT_MAX_GAP_S} s)",
    )


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hexfault eval``."""
    rep = evaluate(args.logs, max_gap_s=args.max_gap)
    if args.json == "-":
        json.dump(rep.to_json(), sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(format_report(rep))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rep.to_json(), indent=2) + "\n")
    return 0


HELP = "score recorded decisions and fault states against simulator ground truth"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault eval`` to the ``hexfault`` command."""
    p = subparsers.add_parser(
        "eval", help=HELP,
        description="Score the decisions in an MCAP recording against the simulator's ground "
        "truth: accuracy, sensitivity/specificity of fault detection, time from fault onset "
        "to the first decision naming the right joint, and false alarms per hour of healthy "
        "walking; and, from the recorded fault states (hexfault/<robot>/status), each fault "
        "episode's first declaration (right / wrong joint, unknown, never), the time to it, and "
        "false declarations per hour of healthy time.",
    )
    add_arguments(p)
    p.set_defaults(func=run)
