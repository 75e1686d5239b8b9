"""Benchmark report: the console table, ``results.json``, ``results.md`` and PNG figures.

Figures (matplotlib, Agg backend, no display needed), per protocol ``<p>``:

- ``fig3_models_<p>.png``: test accuracy, macro sensitivity and macro specificity of the six
  models, mean over seeds with the std as error bars (the paper's Figure 3);
- ``fig4_per_joint_<p>.png``: per-class recall (healthy and joints 0..17) of SGRF, PFRF, TSRF
  (the paper's Figure 4);
- ``confusion_<p>_<model>.png``: test confusion matrix summed over seeds, row-normalised.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hexfault.vocab import CLASSES

_TABLE_METRICS = (
    ("accuracy", "acc"),
    ("sensitivity", "sens"),
    ("specificity", "spec"),
    ("detection_sensitivity", "det-sens"),
    ("detection_specificity", "det-spec"),
)


def _ms(d: dict[str, Any]) -> str:
    if d.get("mean") is None:
        return "n/a"
    return f"{d['mean']:.4f} ± {d['std']:.4f}"


def _class_label(c: int) -> str:
    return "H" if c < 0 else str(c)


def text_table(results: dict[str, Any]) -> str:
    """Plain-text table: per protocol, per model, train and test metrics (mean ± std)."""
    lines = []
    seeds = results["config"]["seeds"]
    for proto, pr in results["protocols"].items():
        lines.append(
            f"protocol {proto} ({pr['split_note'] if isinstance(pr['split_note'], str) else '...'}"
            f"; seeds {','.join(map(str, seeds))}; features {results['config']['feature_set']})"
        )
        cells = " ".join(f"{short:>17}" for _, short in _TABLE_METRICS)
        head = f"{'model':<6} {'part':<5} {cells}"
        lines.append(head)
        lines.append("-" * len(head))
        for model, s in pr["summary"].items():
            for part in ("train", "test"):
                cells = " ".join(f"{_ms(s[part][m]):>17}" for m, _ in _TABLE_METRICS)
                lines.append(f"{model:<6} {part:<5} {cells}")
        lines.append("")
    return "\n".join(lines)


def markdown(results: dict[str, Any]) -> str:
    """The Markdown report: data, config, Tables 2/3 per protocol, protocol comparison."""
    cfg, data = results["config"], results["data"]
    out = [
        "# hexfault benchmark",
        "",
        f"- data: `{data['source']}` (sha256 `{data['sha256'] or 'n/a'}`), {data['n_rows']} rows,"
        f" {data['n_runs'] if data['n_runs'] is not None else 'no'} runs",
        f"- boundary rows dropped: {len(data['dropped_boundary_lines'])}; "
        f"detected but kept: {data['boundary_rows_kept']}; rows in time order: "
        f"{data['in_time_order']}",
        f"- features: `{cfg['feature_set']}` ({len(cfg['feature_columns'])} columns); "
        f"seeds: {cfg['seeds']}; test fraction {cfg['test_fraction']}; trees per forest: "
        f"{cfg['n_estimators'] or 'default (100)'}",
        f"- created {results['created_utc']} on {results['machine']['platform']} "
        f"({results['machine']['cpu_count']} CPUs)",
        "",
        "Metrics: accuracy; sensitivity/specificity are macro averages of one-vs-rest over the "
        "classes present; det-sens/det-spec are binary detection (healthy vs any fault). "
        "Values are mean ± std over seeds. See docs/method.md.",
        "",
    ]
    metric_head = " | ".join(short for _, short in _TABLE_METRICS)
    for proto, pr in results["protocols"].items():
        note = pr["split_note"]
        note = note if isinstance(note, str) else "; ".join(note)
        out += [f"## Protocol `{proto}`", "", f"Split: {note}.", ""]
        for part, title in (("train", "Table 2 (training set)"), ("test", "Table 3 (test set)")):
            out += [f"### {title}", "", f"| model | {metric_head} |", "|---" * 6 + "|"]
            for model, s in pr["summary"].items():
                out.append(
                    f"| {model} | " + " | ".join(_ms(s[part][m]) for m, _ in _TABLE_METRICS) + " |"
                )
            out.append("")
        tsrf = pr["summary"].get("TSRF")
        if tsrf:
            out += [
                f"TSRF: theta {_ms(tsrf['theta'])}, share of test rows answered by stage 2 "
                f"{_ms(tsrf['stage2_share_test'])} (beta "
                f"{pr['runs'][[r['model'] for r in pr['runs']].index('TSRF')]['tsrf']['beta']}). "
                f"Stage 1 alone: test accuracy {_ms(tsrf['stage1_only_test_accuracy'])}. On the "
                f"rows sent to stage 2: stage-1 accuracy {_ms(tsrf['low_conf_stage1_accuracy'])}"
                f", stage-2 accuracy {_ms(tsrf['low_conf_stage2_accuracy'])}.",
                "",
            ]
        out += [
            f"![models](fig3_models_{proto}.png) ![per joint](fig4_per_joint_{proto}.png)",
            "",
        ]
    if len(results["protocols"]) > 1:
        protos = list(results["protocols"])
        out += [
            "## Protocols side by side (test accuracy, mean ± std)",
            "",
            "| model | " + " | ".join(protos) + " |",
            "|---" * (len(protos) + 1) + "|",
        ]
        models = list(next(iter(results["protocols"].values()))["summary"])
        for m in models:
            cells = [_ms(results["protocols"][p]["summary"][m]["test"]["accuracy"]) for p in protos]
            out.append(f"| {m} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def _figures(results: dict[str, Any], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    labels = [_class_label(c) for c in CLASSES]
    for proto, pr in results["protocols"].items():
        summary = pr["summary"]
        models = list(summary)
        fig, ax = plt.subplots(figsize=(8, 4))
        width = 0.27
        for k, metric in enumerate(("accuracy", "sensitivity", "specificity")):
            title = metric
            means = [summary[m]["test"][metric]["mean"] or 0.0 for m in models]
            stds = [summary[m]["test"][metric]["std"] or 0.0 for m in models]
            ax.bar(np.arange(len(models)) + (k - 1) * width, means, width, yerr=stds,
                   label=title, capsize=2)
        ax.set_xticks(np.arange(len(models)), models)
        ax.set_ylim(0, 1.18)
        ax.set_ylabel("test score (macro one-vs-rest)")
        ax.set_title(f"Six models, protocol {proto} (cf. paper Fig. 3)")
        ax.legend(loc="upper center", ncol=3, fontsize=8)
        fig.tight_layout()
        p = out / f"fig3_models_{proto}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)

        forests = [m for m in ("SGRF", "PFRF", "TSRF") if m in summary]
        if forests:
            fig, ax = plt.subplots(figsize=(10, 4))
            width = 0.8 / len(forests)
            for k, m in enumerate(forests):
                rec = [summary[m]["per_class_recall"][str(c)] for c in CLASSES]
                vals = [np.nan if r is None else r for r in rec]
                ax.bar(np.arange(len(CLASSES)) + (k - (len(forests) - 1) / 2) * width, vals,
                       width, label=m)
            ax.set_xticks(np.arange(len(CLASSES)), labels)
            ax.set_xlabel("class (H = healthy, 0..17 = paused joint)")
            ax.set_ylabel("test recall")
            ax.set_ylim(0, 1.05)
            ax.set_title(f"Per-joint accuracy, protocol {proto} (cf. paper Fig. 4)")
            ax.legend(fontsize=8)
            fig.tight_layout()
            p = out / f"fig4_per_joint_{proto}.png"
            fig.savefig(p, dpi=100)
            plt.close(fig)
            written.append(p)

        for m in models:
            cm = np.asarray(summary[m]["confusion"], dtype=float)
            rows = cm.sum(axis=1, keepdims=True)
            norm = np.divide(cm, rows, out=np.zeros_like(cm), where=rows > 0)
            fig, ax = plt.subplots(figsize=(6, 5.4))
            im = ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
            ax.set_xticks(np.arange(len(CLASSES)), labels, fontsize=7)
            ax.set_yticks(np.arange(len(CLASSES)), labels, fontsize=7)
            ax.set_xlabel("predicted")
            ax.set_ylabel("true")
            acc = summary[m]["test"]["accuracy"]["mean"]
            ax.set_title(f"{m}, protocol {proto}: accuracy {acc:.3f}")
            fig.colorbar(im, ax=ax, fraction=0.046, label="share of true class")
            fig.tight_layout()
            p = out / f"confusion_{proto}_{m}.png"
            fig.savefig(p, dpi=100)
            plt.close(fig)
            written.append(p)
    return written


def write_report(results: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """Write ``results.json``, ``results.md`` and the figures into ``out_dir``; list them."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jpath = out / "results.json"
    tmp = jpath.with_name("results.json.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(_clean(results), f, indent=1, allow_nan=False, default=_json_default)
        f.write("\n")
    tmp.replace(jpath)
    mpath = out / "results.md"
    mpath.write_text(markdown(results) + "\n", encoding="utf-8")
    return [jpath, mpath, *_figures(results, out)]


def _clean(o: Any) -> Any:
    """NaN/inf become None so results.json is strict JSON."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    return o


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
