"""Print the README's fault-state table from ``benchmarks/results/diagnosis.json``.

Run: ``.venv/bin/python benchmarks/diagnosis_table.py [results.json]`` and paste the output
(``A.json --compare B.json``: the headline figures of the rows both files have, side by side;
``A.json --intervals``: the headline shares and rates with their 95 % intervals, per decision
with whole walks resampled);
every figure comes from the results file, none is typed by hand (``diagnosis.json``: the
defaults; ``diagnosis_linear.json``: with the linear evidence model;
``diagnosis_change.json``: with the change score; ``diagnosis_weak.json``: with weak walks
in the training data, and that mode's walks read apart; ``diagnosis_mirror.json``: with the
left-right mirror images; ``diagnosis_mined.json``: with the hard healthy rows of a pool of
healthy walks).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} s"


def row(name: str, r: dict[str, Any]) -> str:
    e, h, u, d = r["episodes"], r["healthy"], r["unseen"], r["per_decision"]
    return (
        f"| {name} | {_pct(e['right_share'])} | {_pct(e['wrong_joint_share'])} | "
        f"{_pct(e['unknown_share'])} / {_pct(e['never_share'])} | "
        f"{_s(e['latency_median_s'])} / {_s(e['latency_p90_s'])} | "
        f"{h['false_declarations']} in {h['robot_hours']:.1f} h | "
        f"{h['suspect_episodes_per_hour']:.2f} | {_pct(d['accuracy_fault_walks'])}{_ev(d)} | "
        f"{_pct(u['unknown_or_right_leg_share'])} / {_pct(u['confident_wrong_joint_share'])} | "
        f"{_share(d)} |"
    )


def _ev(d: dict[str, Any]) -> str:
    """The argmax accuracy of the state's evidence, when it differs from stage 1's (the
    linear evidence model is on)."""
    if not d.get("linear_share"):
        return ""
    return f" (evidence {_pct(d['evidence_accuracy_fault_walks'])})"


def _share(d: dict[str, Any]) -> str:
    by = d.get("stage2_share_by_walks")
    if not by:
        return _pct(d.get("stage2_share_new_walks"))
    return (f"{_pct(d['stage2_share_new_walks'])} (faulty {_pct(by['fault'])}, healthy "
            f"{_pct(by['healthy'])})")


def _outcomes(c: dict[str, int]) -> str:
    """``{"right": 15, "never": 3}`` -> ``"15 of 18 right joint, 3 never declared"``."""
    words = {"right": "right joint", "right-leg": "right leg", "unknown": "unknown-fault",
             "wrong": "wrong joint", "never": "never declared", "false": "before onset"}
    n = sum(c.values())
    parts = [f"{c[k]} {words.get(k, k)}" for k in words if c.get(k)]
    return f"{n} walks: " + ", ".join(parts) if n else "no walks"


def rows(doc: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """``(name, result)`` of every table row of a results file, in the table's order."""
    names = {"10": "TSRF, 10 runs/class", "4": "TSRF, 4 runs/class",
             "default": "default model of `hexfault up`"
             + (f" ({lda} discriminant directions)"
                if (lda := doc["results"].get("default", {}).get("recipe", {})
                    .get("lda_components")) else "")}
    out: list[tuple[str, dict[str, Any]]] = []
    for key, r in doc["results"].items():
        if "trained_modes" in r:  # "10+weak10": 10 walks per joint of another fault mode
            rpc, added = key.split("+")
            mode = added.rstrip("0123456789")
            names[key] = (f"TSRF, {rpc} runs/class + {added[len(mode):]} {mode} walks per "
                          "joint")
        elif "+" in key:
            # "10+lda18", "10+30h+aug8", "4+mirror+lda18", "4+30h+aug8+mirror+lda18",
            # "10+mine300": the discriminant directions, more healthy runs, the transplant,
            # the mirror, the hard healthy rows of a pool.
            rpc, *parts = key.split("+")
            opts = {p.rstrip("0123456789"): p[len(p.rstrip("0123456789")):] for p in parts}
            healthy = next((p[:-1] for p in parts if p.endswith("h") and p[:-1].isdigit()),
                           None)
            names[key] = ("TSRF" + (f" + {opts['lda']} discriminant directions"
                                    if "lda" in opts else "")
                          + (" + mirror" if "mirror" in opts else "") + f", {rpc} runs/class"
                          + (f" + {healthy} more healthy runs" if healthy else "")
                          + (f", transplant onto {opts['aug']}" if "aug" in opts else "")
                          + (f", hard healthy rows of {opts['mine']} pool walks"
                             if "mine" in opts else ""))
        out.append((names.get(key, key), r))
        if "cautious_profile" in r:
            out.append((f"{names.get(key, key)}, cautious profile", r["cautious_profile"]))
        for model, o in r.get("other_models", {}).items():
            # One-stage models measured offline (a bundle holds TSRF): no stage-2 share.
            out.append((f"{model}, {key} runs/class (offline)", o))
    return out


def _machine(doc: dict[str, Any]) -> str:
    m = doc["machine"]
    return f"{m.get('cpu', m.get('processor', '?'))}, {m.get('cpus', m.get('cpu_count', '?'))} CPUs"


def compare(a: dict[str, Any], b: dict[str, Any]) -> None:
    """Rows present in both files, the headline figures side by side (``a / b``)."""
    print(f"Figures as `{a['date_utc'][:16]} / {b['date_utc'][:16]}` UTC ({_machine(a)} / "
          f"{_machine(b)}):\n")
    print("| model | episodes right | wrong joint | never | median to declare "
          "| false declarations in 10.2 h | per decision (faulty walks) "
          "| unseen: unknown or right leg |")
    print("|---|---|---|---|---|---|---|---|")
    other = dict(rows(b))
    for name, r in rows(a):
        if name not in other:
            continue
        pair = (r, other[name])
        e = [x["episodes"] for x in pair]
        print(f"| {name} | {_pct(e[0]['right_share'])} / {_pct(e[1]['right_share'])} | "
              f"{_pct(e[0]['wrong_joint_share'])} / {_pct(e[1]['wrong_joint_share'])} | "
              f"{_pct(e[0]['never_share'])} / {_pct(e[1]['never_share'])} | "
              f"{_s(e[0]['latency_median_s'])} / {_s(e[1]['latency_median_s'])} | "
              f"{pair[0]['healthy']['false_declarations']} / "
              f"{pair[1]['healthy']['false_declarations']} | "
              f"{_pct(pair[0]['per_decision']['accuracy_fault_walks'])} / "
              f"{_pct(pair[1]['per_decision']['accuracy_fault_walks'])} | "
              f"{_pct(pair[0]['unseen']['unknown_or_right_leg_share'])} / "
              f"{_pct(pair[1]['unseen']['unknown_or_right_leg_share'])} |")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a share ``k / n`` (fine at 0 and at n, unlike k/n +- 2 SE)."""
    if n == 0:
        return 0.0, 1.0
    centre = (k + z * z / 2) / (n + z * z)
    half = z * math.sqrt(k * (n - k) / n + z * z / 4) / (n + z * z)
    return max(0.0, centre - half), min(1.0, centre + half)


def poisson(k: int) -> tuple[float, float]:
    """Exact (Garwood) 95 % interval of a Poisson count ``k``."""
    from scipy.stats import chi2

    return (0.0 if k == 0 else float(chi2.ppf(0.025, 2 * k)) / 2,
            float(chi2.ppf(0.975, 2 * k + 2)) / 2)


WALK_RESAMPLES = 2000
"""Walk resamples of the per-decision interval."""


def walk_bootstrap(counts: list[list[int]], resamples: int = WALK_RESAMPLES, seed: int = 0
                   ) -> tuple[float, float]:
    """95 % percentile interval of the per-decision accuracy ``sum(right) / sum(decisions)``
    with whole walks resampled (``counts``: ``[right, decisions]`` per walk): the decisions of
    one walk are not independent, so a binomial interval over decisions would be far too
    narrow. Seeded: the same counts give the same interval."""
    import numpy as np

    c = np.asarray(counts, dtype=np.float64).reshape(-1, 2)
    if c.shape[0] == 0 or c[:, 1].sum() <= 0:
        return 0.0, 1.0
    idx = np.random.default_rng(seed).integers(0, c.shape[0], size=(resamples, c.shape[0]))
    acc = c[idx, 0].sum(axis=1) / np.maximum(c[idx, 1].sum(axis=1), 1.0)
    lo, hi = np.quantile(acc, [0.025, 0.975])
    return float(lo), float(hi)


def _decision_interval(d: dict[str, Any]) -> str:
    """Per-decision accuracy with its walk-bootstrap interval (results files before
    2026-12-18 17:46 UTC hold no per-walk counts: the accuracy alone)."""
    acc = _pct(d["accuracy_fault_walks"])
    counts = d.get("fault_walk_decisions")
    if not counts:
        return acc
    lo, hi = walk_bootstrap(counts)
    return f"{acc} ({100 * lo:.1f}-{100 * hi:.1f} %)"


def intervals(doc: dict[str, Any]) -> None:
    """The headline shares and rates of every row with their 95 % intervals: what a set of this
    size can and cannot show."""
    def share(k: int, n: int) -> str:
        lo, hi = wilson(k, n)
        return f"{k} of {n} ({100 * lo:.1f}-{100 * hi:.1f} %)"

    print("| model | episodes right | wrong joint | false declarations, per robot-hour "
          "| unseen: unknown or right leg | per decision (faulty walks) |")
    print("|---|---|---|---|---|---|")
    for name, r in rows(doc):
        e, h, u = r["episodes"], r["healthy"], r["unseen"]
        n, nu = e["n"], u["n"]
        k_f, hours = h["false_declarations"], h["robot_hours"]
        lo, hi = poisson(k_f)
        print(f"| {name} | {share(round(e['right_share'] * n), n)} | "
              f"{share(round(e['wrong_joint_share'] * n), n)} | {k_f} in {hours:.1f} h "
              f"({lo / hours:.2f}-{hi / hours:.2f}) | "
              f"{share(round(u['unknown_or_right_leg_share'] * nu), nu)} | "
              f"{_decision_interval(r['per_decision'])} |")
    n = next(r["episodes"]["n"] for _, r in rows(doc))
    need = next(m for m in range(1, 100_000) if wilson(m, m)[0] >= 0.99)
    print(f"\n95 % intervals (Wilson for shares, exact Poisson for counts, whole walks "
          f"resampled {WALK_RESAMPLES} times for per decision). Even {n} of {n} "
          f"right would give a lower bound of {100 * wilson(n, n)[0]:.1f} %: showing >= 99 % "
          f"takes {need} walks without a miss.")


def main() -> int:
    args = sys.argv[1:]
    if len(args) == 3 and args[1] == "--compare":
        compare(json.loads(Path(args[0]).read_text()), json.loads(Path(args[2]).read_text()))
        return 0
    if len(args) == 2 and args[1] == "--intervals":
        intervals(json.loads(Path(args[0]).read_text()))
        return 0
    if len(args) > 1 or (args and args[0].startswith("-")):
        print("usage: diagnosis_table.py [results.json [--compare other.json | --intervals]]",
              file=sys.stderr)
        return 2
    path = Path(args[0] if args else Path(__file__).with_name("results") / "diagnosis.json")
    doc = json.loads(path.read_text())
    print("| model | episodes right | wrong joint | unknown / never | to declare: median / p90 "
          "| false declarations | suspect episodes per h | per decision (faulty walks) "
          "| unseen modes: unknown or right leg / wrong joint | stage-2 share (all walks) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, r in rows(doc):
        print(row(name, r))
    for key, r in doc["results"].items():
        if "row_split_theta" in r:
            rs = r["row_split_theta"]
            print(f"\nTheta calibrated on rows of the training runs instead ({key} runs/class, "
                  f"theta {rs['theta']:.3f}): stage-2 share on the new walks "
                  f"{_pct(rs['stage2_share_new_walks'])}.")
    for key, r in doc["results"].items():
        # A mode added to the training data is no longer unseen: its walks of the unseen set
        # are read per mode, beside the same walks under the locked-only model.
        for mode in r.get("trained_modes", [])[1:]:
            base = doc["results"].get(key.split("+")[0], {}).get("unseen", {})
            print(f"\n{mode} walks of the unseen-mode set ({mode} now in the training data): "
                  f"{_outcomes(r['unseen']['by_mode'].get(mode, {}))}; trained on locked "
                  f"walks only: {_outcomes(base.get('by_mode', {}).get(mode, {}))}.")
    cost = doc.get("cost") or {}  # None when the run measured no plain TSRF row
    print(f"\n{doc['date_utc'][:10]}, {_machine(doc)}; seeds {doc['seeds']}; unseen modes "
          f"{', '.join(doc['unseen_modes'])}"
          + (f"; cost per decision: tracker {cost['tracker_update_us']:.0f} µs + novelty "
             f"{cost['novelty_us']:.0f} µs" if cost else "")
          + (f" + evidence blend {cost['evidence_us']:.0f} µs"
             if cost.get("linear_share") else "")
          + (f" + change score (when on) {cost['change_us']:.0f} µs"
             if cost.get("change_us") else "")
          + (f" + regularity {cost['regularity_us']:.0f} µs"
             if cost.get("regularity_us") else "")
          + (f"; tracker overrides {doc['tracker_overrides']}"
             if doc.get("tracker_overrides") else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
