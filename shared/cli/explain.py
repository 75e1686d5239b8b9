"""``hexfault explain``: why the fault state of one recorded run went where it went.

Replays one run of a data set (a CSV in the paper's format with a ``run`` and a ``t`` column,
e.g. from ``hexfault simulate --sample-interval 0.1``) through the bundle's stage 1, novelty
score and :class:`~hexfault.diagnosis.FaultTracker` (the objects stage 1 runs), prints every
state change with its reason and, for a declaration, its evidence (top-3 joints, the leg, the
features furthest from the healthy reference with the gait phase of their peak deviation),
and draws a PNG: the probability of healthy and of the leading joints over time, the true
onset (when the file has it), the estimated onset and the declaration, and the z-scores of the
features that drove it.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np

from hexfault.errors import ConfigError, DataFormatError

log = logging.getLogger("hexfault.cli.explain")

HELP = "explain the fault state of one recorded run (text + PNG)"


def explain_run(model_dir: str | Path, data: str | Path, run: str,
                overrides: dict[str, float] | None = None) -> dict[str, Any]:
    """Replay run ``run`` of ``data`` through the model's fault-state layer; the result map
    (times ``t`` s, probabilities, state changes, evidence) used by the text and the PNG."""
    from hexfault.diagnosis import FAULT, UNKNOWN_FAULT, DiagnosisModel, TrackerParams, replay
    from hexfault.inference.bundle import load_stage1
    from hexfault.method.dataset import feature_matrix, load_csv

    model = load_stage1(model_dir)
    dm = DiagnosisModel.of_manifest(model.manifest)
    if dm is None:
        raise ConfigError(f"{model_dir}: this bundle has no diagnosis model (train it again "
                          "with this hexfault)")
    params = dict(dm.params)
    params.update(overrides or {})
    tp = TrackerParams.from_dict(params)
    ds = load_csv(data)
    if ds.run is None or ds.t is None:
        raise DataFormatError(f"{data}: explain needs a run and a t column (one run at a time, "
                              "in time order)")
    runs = {str(r) for r in np.unique(ds.run)}
    if str(run) not in runs:
        some = ", ".join(sorted(runs, key=lambda s: (len(s), s))[:10])
        raise ConfigError(f"run {run!r} is not in {data} (runs: {some}...)")
    sel = np.flatnonzero(np.array([str(r) for r in ds.run]) == str(run))
    sel = sel[np.argsort(ds.t[sel], kind="stable")]
    x = feature_matrix(ds, model.feature_set)[sel]
    t = ds.t[sel]
    labels = ds.labels[sel]
    onset = None
    if "onset" in ds.extra:
        o = float(np.asarray(ds.extra["onset"], dtype=float)[sel][0])
        onset = o if np.isfinite(o) else None
    p1 = model.proba(model.scale(x))
    nov = dm.novelty_batch(x)
    changes = []
    for s in replay(t, p1, model.classes, tp, dm, x, novelty=nov)[0]:
        entry: dict[str, Any] = {"t": s.t, "state": s.state, "joint": s.joint, "leg": s.leg,
                                 "segment": s.segment, "confidence": s.confidence,
                                 "reason": s.reason}
        if s.state in (FAULT, UNKNOWN_FAULT):
            ev = s.evidence
            entry.update(onset_t=s.onset_t, declared_t=s.declared_t,
                         top_joints=ev.top_joints, top_p=ev.top_p, evidence_leg=ev.leg,
                         features=ev.features, z=ev.z, phase=ev.phase)
        changes.append(entry)
    true_label = int(labels.max()) if labels.size else -1
    return {"run": str(run), "t": t, "p1": p1, "novelty": nov, "x": x, "changes": changes,
            "true_label": true_label, "onset": onset, "classes": model.classes,
            "diag": dm, "model_id": model.model_id}


def format_explanation(res: dict[str, Any]) -> str:
    """The text report of :func:`explain_run`."""
    from hexfault.vocab import class_name

    truth = class_name(res["true_label"])
    onset = res["onset"]
    lines = [f"run {res['run']} (model {res['model_id']}): truth {truth}"
             + (f", onset {onset:.2f} s" if onset is not None else "")
             + f", {len(res['t'])} decisions from {res['t'][0]:.1f} to {res['t'][-1]:.1f} s"]
    if not res["changes"]:
        lines.append("  the state stayed ok for the whole run")
    for c in res["changes"]:
        lines.append(f"  t={c['t']:7.2f} s  {c['state']:<13} {c['reason']}")
        if "top_joints" in c:
            top = ", ".join(f"J{j} {p:.3f}" for j, p in zip(c["top_joints"], c["top_p"],
                                                            strict=True))
            lines.append(f"      top joints: {top}; leg {c['evidence_leg']}")
            if onset is not None:
                lines.append(f"      onset {onset:.2f} s -> declared {c['declared_t']:.2f} s "
                             f"({c['declared_t'] - onset:.2f} s later); estimated onset "
                             f"{c['onset_t']:.2f} s")
            for n, z, ph in zip(c["features"], c["z"], c["phase"], strict=True):
                where = f", peak deviation at gait phase {ph:.2f}" if ph >= 0 else ""
                lines.append(f"      {n:<18} z = {z:+6.2f}{where}")
    return "\n".join(lines)


def draw(res: dict[str, Any], png: str | Path) -> Path:
    """The PNG of :func:`explain_run`: confidences over time, onset and declaration marked,
    and the z-scores of the features that drove the declaration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, p1 = res["t"], res["p1"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True,
                                   gridspec_kw={"height_ratios": [3, 2]})
    ax1.plot(t, p1[:, 0], color="0.4", lw=1.5, label="healthy")
    joints = np.argsort(-p1[:, 1:].max(axis=0))[:4]
    for j in joints:
        ax1.plot(t, p1[:, 1 + j], lw=1.2, label=f"joint {j}")
    decl = next((c for c in res["changes"] if "declared_t" in c), None)
    if res["onset"] is not None:
        for ax in (ax1, ax2):
            ax.axvline(res["onset"], color="k", ls="--", lw=1)
        ax1.text(res["onset"], 1.02, " true onset", fontsize=8)
    if decl is not None:
        for ax in (ax1, ax2):
            ax.axvline(decl["declared_t"], color="r", lw=1.2)
            ax.axvspan(decl["onset_t"], decl["declared_t"], color="r", alpha=0.08)
        what = (f"declared {decl['state']}" + (f" J{decl['joint']}" if decl["joint"] >= 0
                                               else ""))
        ax1.text(decl["declared_t"], 0.9, f" {what}", color="r", fontsize=8)
    ax1.set_ylabel("stage-1 probability")
    ax1.set_ylim(-0.02, 1.08)
    ax1.legend(loc="center left", fontsize=8)
    from hexfault.vocab import class_name

    ax1.set_title(f"run {res['run']}: truth {class_name(res['true_label'])} - fault state "
                  f"replay (model {res['model_id']})")
    dm = res["diag"]
    names = decl["features"] if decl is not None else []
    if not names:  # no declaration: the features that moved most on average
        z = (res["x"] - dm.healthy_mean) / dm.healthy_std
        names = [dm.columns[i] for i in np.argsort(-np.abs(z).mean(axis=0))[:5]]
    for n in names:
        i = dm.columns.index(n)
        ax2.plot(t, (res["x"][:, i] - dm.healthy_mean[i]) / dm.healthy_std[i], lw=1, label=n)
    ax2.plot(t, res["novelty"], color="k", lw=0.8, ls=":", label="novelty")
    ax2.set_ylabel("z vs healthy reference")
    ax2.set_xlabel("t [s]")
    ax2.legend(loc="upper left", fontsize=8, ncol=3)
    fig.tight_layout()
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hexfault explain``."""
    from hexfault.stage1.cli import diagnosis_overrides

    res = explain_run(args.model, args.data, args.run, diagnosis_overrides(args))
    print(format_explanation(res))
    png = args.png or f"explain-run{res['run']}.png"
    print(f"figure: {draw(res, png)}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault explain``."""
    p = subparsers.add_parser(
        "explain", help=HELP,
        description="Replay one run of a data set through the model's fault-state layer "
        "(stage-1 probabilities, novelty, the latched state machine) and show why it declared "
        "what it declared: every state change, the top joints, the leg, and the features "
        "furthest from the healthy reference with the gait phase of their peak deviation; "
        "plus a PNG of the confidences over time. Use a data set sampled like the live "
        "pipeline (hexfault simulate --sample-interval 0.1) to see the live timing.")
    p.add_argument("--model", required=True, metavar="DIR", help="model bundle folder")
    p.add_argument("--data", required=True, metavar="CSV", help="data set with run and t columns")
    p.add_argument("--run", required=True, metavar="N", help="the run id to explain")
    p.add_argument("--png", default=None, metavar="FILE",
                   help="figure path (default explain-run<N>.png)")
    p.add_argument("--auto-clear", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--stale-after", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--diagnosis", action="append", default=[], metavar="NAME=VALUE",
                   help="override a fault-state parameter (as hexfault stage1 --diagnosis)")
    p.set_defaults(func=run)
