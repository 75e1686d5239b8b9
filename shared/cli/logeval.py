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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hexfault.errors import DataFormatError, PayloadError
from hexfault.runtime import recording

log = logging.getLogger("hexfault.eval")

#: Decisions further apart than this (s, source time) leave the gap uncovered in healthy time.
DEFAULT_MAX_GAP_S = 1.0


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


def load_records(
    paths: Iterable[Path], stats: recording.ReadTotals | None = None,
    statuses: dict[str, list[StatusRow]] | None = None,
    bad_by_topic: dict[str, int] | None = None,
    recorders: dict[str, dict[str, int]] | None = None,
) -> tuple[dict[str, list[DecisionRow]], dict[str, list[TruthRow]], int]:
    """Decisions and truth per robot from the msgpack channels, plus the bad-payload count;
    what could not be read is added to ``stats``, fault-state changes to ``statuses``; bad
    payloads of every topic are counted into ``bad_by_topic`` and the recorders' last health
    counters kept in ``recorders``."""
    from hexfault.runtime.messages import Decision, Status, Truth

    decisions: dict[str, list[DecisionRow]] = {}
    truths: dict[str, list[TruthRow]] = {}
    bad = 0
    for path in paths:
        for topic, encoding, data in iter_raw(path, stats):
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
                    if statuses is not None and st.change:
                        statuses.setdefault(st.robot, []).append(
                            StatusRow(st.robot, float(st.t), st.state, int(st.joint),
                                      float(st.declared_t)))
                elif what == "fault":
                    d = Decision.from_bytes(data)
                    decisions.setdefault(d.robot, []).append(
                        DecisionRow(
                            d.robot, float(d.t), int(d.seq), int(d.label), bool(d.fault),
                            int(d.stage), bool(d.degraded),
                        )
                    )
                else:
                    tr = Truth.from_bytes(data)
                    truths.setdefault(tr.robot, []).append(
                        TruthRow(tr.robot, float(tr.t), int(tr.label), str(tr.fault_mode),
                                 None if tr.onset is None else float(tr.onset))
                    )
            except PayloadError as exc:
                bad += 1
                log.warning("%s on %s: bad payload: %s", path.name, topic, exc)
    for rows in decisions.values():
        rows.sort(key=lambda r: (r.t, r.seq))
    for trows in truths.values():
        trows.sort(key=lambda r: r.t)
    for srows in (statuses or {}).values():
        srows.sort(key=lambda r: r.t)
    return decisions, truths, bad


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


def evaluate(
    paths: Sequence[str | os.PathLike[str]], max_gap_s: float = DEFAULT_MAX_GAP_S
) -> EvalReport:
    """Score every robot found in the recording(s) at ``paths`` (files or directories)."""
    files = mcap_files(paths)
    stats = recording.ReadTotals()
    statuses: dict[str, list[StatusRow]] = {}
    by_topic: dict[str, int] = {}
    recorders: dict[str, dict[str, int]] = {}
    decisions, truths, bad = load_records(files, stats, statuses, bad_by_topic=by_topic,
                                          recorders=recorders)
    bad_by_topic = dict(sorted(by_topic.items()))
    rejected: dict[str, int] = {}
    for counters in recorders.values():
        for k, v in counters.items():
            if k.startswith("rejected_") and v:
                rejected[k[len("rejected_"):]] = rejected.get(k[len("rejected_"):], 0) + v
    if not decisions:
        lost = stats.describe()
        raise DataFormatError(
            f"{', '.join(map(str, files))}: no decisions (hexfault/<robot>/fault) recorded"
            + (f"; unreadable: {lost}" if lost else "")
        )
    robots = []
    for robot in sorted(decisions):
        if robot not in truths:
            log.warning("robot %s: decisions but no ground truth (hexfault/%s/truth)", robot, robot)
        score = score_robot(robot, decisions[robot], truths.get(robot, []), max_gap_s)
        (score.coverage_gaps, score.gap_s, score.longest_gap_s,
         score.missing_seq) = coverage(decisions[robot])
        robots.append(score)
        if robot in statuses:
            score_status(robots[-1], statuses[robot], truths.get(robot, []))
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
        truth_records=sum(len(v) for v in truths.values()),
        bad_payloads_by_topic=bad_by_topic,
        recorder_rejected=rejected,
        unreadable=stats,
        status_changes=sum(r.status_changes for r in robots),
        declarations=declared,
        median_time_to_declare_s=statistics.median(ttdecl) if ttdecl else float("nan"),
        false_declarations=false_decl,
        false_declarations_per_hour=(false_decl / (healthy_s / 3600.0) if healthy_s > 0
                                     else float("nan")),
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
        lines.append(f"UNREADABLE: {lost} in {rep.unreadable.files_damaged} file(s); the "
                     "scores cover only the readable messages")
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
        "--max-gap", type=float, default=DEFAULT_MAX_GAP_S, metavar="S",
        help="decision gaps longer than S seconds (source time) do not count as healthy time "
        f"(default {DEFAULT_MAX_GAP_S})",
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
