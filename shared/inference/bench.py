"""The inference benchmark behind ``hexfault bench inference``.

It fits a realistic TSRF (``hexfault.method.tsrf``: 100 fully grown trees per forest, 19 classes,
9 features, ~20k noisy training rows generated with numpy from a seed), saves it as a bundle,
and measures in one run, on this machine:

* stage 1 on one sample through :meth:`hexfault.inference.bundle.Stage1Model.decide_one`
  (scaling, the compact forest, argmax, gate) against scikit-learn's ``predict_proba`` on one row;
* a batch of 10,000 rows (``--batch-rows``), compact forest against scikit-learn with
  ``n_jobs=1``; the result keys ``batch10k_us_per_row`` / ``sklearn_batch10k_us_per_row`` keep
  that historical name whatever the size, and ``batch_rows`` beside them gives the real size;
* the numpy fallback (single row and batch), and stage 2 on one sample;
* the bundle's size on disk against the pickled scikit-learn forests of the same model;
* the resident memory (``VmRSS`` from ``/proc/<pid>/status``) of a separate process that
  loads only the stage-1 half and evaluates it in a loop, next to a process that imports the
  same modules and loads nothing.

Times are wall-clock ``perf_counter_ns`` around each call, in microseconds (µs). The machine is
shared, so the load average before and after is recorded with the results.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from hexfault.provenance import load_average, machine_info

N_CLASSES = 19
N_FEATURES = 9


def _make_data(n_rows: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Noisy 19-class data in 9 features: class centres plus unit noise (overlapping classes).

    Labels are -1..17 like the project's; the overlap makes fully grown trees deep and large,
    as on real gait data.
    """
    rng = np.random.default_rng(seed)
    centres = np.random.default_rng(12345).normal(size=(N_CLASSES, N_FEATURES))
    y = rng.integers(-1, N_CLASSES - 1, n_rows)
    scale = np.array([1.0, 0.1, 1.0, 0.01, 5.0, 5.0, 50.0, 5.0, 0.01])  # unlike feature ranges
    x = (centres[y + 1] * 0.8 + rng.normal(size=(n_rows, N_FEATURES))) * scale
    return x, y


def _naive_kernel() -> Callable[..., None]:
    """The textbook compiled loop, kept as the measured alternative: one tree at a time,
    ``if``/``else`` at every node, one array per node field (feature, threshold, left, right).
    """
    from numba import njit

    @njit(cache=True, nogil=True)
    def naive(x: np.ndarray, roots: np.ndarray, feature: np.ndarray, threshold: np.ndarray,
              right: np.ndarray, kind: np.ndarray, out: np.ndarray) -> None:
        out[:] = 0.0
        for t in range(roots.shape[0]):
            i = roots[t]
            while kind[i] == 0:
                if np.float32(x[feature[i]]) <= threshold[i]:
                    i = i + 1
                else:
                    i = right[i]
            out[right[i]] += 1.0  # pure leaves only (true of the benchmark forests)
        out /= roots.shape[0]

    return naive


def _timeit_us(fn: Callable[[int], object], n: int) -> np.ndarray:
    """Per-call times in µs of ``fn(i)`` for ``i`` in ``range(n)``."""
    out = np.empty(n, dtype=np.float64)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn(i)
        out[i] = clock() - t0
    return out / 1e3


def _stats(t: np.ndarray) -> dict[str, float]:
    return {
        "median_us": round(float(np.median(t)), 3),
        "p99_us": round(float(np.percentile(t, 99)), 3),
        "mean_us": round(float(np.mean(t)), 3),
        "n_calls": int(t.shape[0]),
    }


def _best_of(fn: Callable[[], object], repeats: int) -> float:
    """Fastest of ``repeats`` wall-clock runs of ``fn()``, in seconds."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _proc_status(pid: int) -> dict[str, int]:
    """``VmRSS``, ``VmHWM``, ``RssAnon``, ``RssFile`` (kB) of process ``pid``."""
    out: dict[str, int] = {}
    with open(f"/proc/{pid}/status", encoding="utf-8") as fh:
        for line in fh:
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM", "RssAnon", "RssFile"):
                out[key + "_kB"] = int(rest.split()[0])
    return out


def _child_rss(bundle: Path | None, no_numba: bool = False, settle_s: float = 1.0,
               timeout_s: float = 300.0) -> dict:
    """Start ``python -m hexfault.inference.bench --rss-child`` and read its /proc status.

    The child loads the stage-1 half (or nothing, for ``bundle=None``), warms up, prints
    ``ready`` and keeps evaluating ``decide_one`` until its stdin closes; the parent samples
    ``/proc/<pid>/status`` while the loop runs. With ``no_numba`` the child cannot import
    numba and runs the numpy fallback (what a robot without numba would pay).
    """
    cmd = [sys.executable, "-m", "hexfault.inference.bench", "--rss-child",
           str(bundle) if bundle is not None else "-", "no-numba" if no_numba else "numba"]
    with subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) as p:
        try:
            assert p.stdout is not None and p.stdin is not None
            line = p.stdout.readline().strip()
            if line != "ready":
                raise RuntimeError(f"RSS child did not start (said {line!r})")
            time.sleep(settle_s)
            status = _proc_status(p.pid)
            p.stdin.close()
            tail = p.stdout.read()
            p.wait(timeout=timeout_s)
        finally:
            if p.poll() is None:
                p.kill()
    calls = json.loads(tail or "{}").get("calls", 0)
    return {**status, "calls_while_sampled": calls}


def _rss_child_main(bundle: str, no_numba: bool) -> int:
    """Body of the RSS child process (see :func:`_child_rss`)."""
    import threading

    if no_numba:
        sys.modules["numba"] = None  # type: ignore[assignment]  # "import numba" now fails

    from hexfault.inference.bundle import load_stage1

    model = None
    if bundle != "-":
        model = load_stage1(bundle)
        model.forest.warmup()
    stop = threading.Event()

    def _wait_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=_wait_stdin, daemon=True).start()
    x = np.zeros(N_FEATURES) if model is None else np.zeros(model.n_features)
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(64, x.shape[0]))
    print("ready", flush=True)
    calls = 0
    while not stop.is_set():
        if model is not None:
            for i in range(64):
                model.decide_one(rows[i])
            calls += 64
        else:
            time.sleep(0.01)
    print(json.dumps({"calls": calls}), flush=True)
    return 0


def run(
    make_model: Callable[..., Any],
    predict_gated: Callable[[Any, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    trees: int = 100,
    rows: int = 25_000,
    seed: int = 0,
    single_calls: int = 3000,
    sklearn_single_calls: int = 200,
    batch_rows: int = 10_000,
    measure_rss: bool = True,
    n_jobs_fit: int = 2,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fit, save, load and time a TSRF; return the results dict (see the module docstring).

    ``make_model`` and ``predict_gated`` are :mod:`hexfault.method.baselines`' (the command
    line passes them in, so this layer needs nothing of the offline method): the first builds
    the TSRF pipeline, the second is the scikit-learn reference the bundle must agree with.
    """
    from hexfault.inference.bundle import load_bundle, load_stage1, load_stage2, save_bundle
    from hexfault.inference.forest import NUMBA_AVAILABLE, CompactForest

    say = log or (lambda _msg: None)
    load_before = load_average()
    x, y = _make_data(rows, seed)
    xt, _ = _make_data(max(batch_rows, single_calls), seed + 1)
    say(f"fitting TSRF: {trees} trees per forest, {rows} rows (80% train, 20% validation)")
    t0 = time.perf_counter()
    pipe = make_model("TSRF", random_state=seed, n_estimators=trees, max_rounds=0, n_folds=2,
                      n_jobs=n_jobs_fit)
    pipe.fit(x, y)
    fit_s = time.perf_counter() - t0
    clf = pipe.named_steps["clf"]
    scaler = pipe.named_steps["scale"]
    for forest in (clf.stage1_, clf.stage2_):
        forest.set_params(n_jobs=1)  # the comparison is against one core

    results: dict[str, Any] = {
        "benchmark": "inference",
        "date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "loadavg_before": load_before,
        "config": {"trees": trees, "rows": rows, "train_rows": int(round(rows * 0.8)),
                   "classes": N_CLASSES, "features": N_FEATURES, "seed": seed,
                   "single_calls": single_calls, "sklearn_single_calls": sklearn_single_calls,
                   "batch_rows": batch_rows, "fit_seconds": round(fit_s, 1)},
        "fast_path": "numba" if NUMBA_AVAILABLE else "numpy",
    }
    with tempfile.TemporaryDirectory(prefix="hexfault-bench-") as tmp:
        path = save_bundle(Path(tmp) / "model", pipe, feature_set="synthetic",
                           feature_columns=[f"f{i}" for i in range(N_FEATURES)],
                           sample_interval_s=0.02, train_data_sha256="synthetic",
                           metrics={})
        files = [p for p in path.rglob("*") if p.is_file()]
        bundle_bytes = sum(p.stat().st_size for p in files)
        stage1_bytes = sum(p.stat().st_size for p in files
                           if p.relative_to(path).parts[0] in ("stage1", "manifest.json"))
        pickle_bytes = len(pickle.dumps((clf.stage1_, clf.stage2_), protocol=5))
        s1 = load_stage1(path)
        s2 = load_stage2(path)
        bundle = load_bundle(path)
        results["size"] = {
            "bundle_bytes": bundle_bytes,
            "stage1_half_bytes": stage1_bytes,
            "sklearn_pickle_bytes": pickle_bytes,
            "bundle_over_pickle": round(bundle_bytes / pickle_bytes, 4),
            "stage1_nodes": s1.forest.n_nodes,
            "stage2_nodes": s2.forest.n_nodes,
            "stage1_impure_leaves": int(s1.forest.leaf_ptr.shape[0] - 1),
        }
        say(f"bundle {bundle_bytes / 1e6:.1f} MB vs pickled forests {pickle_bytes / 1e6:.1f} MB")

        # ---- correctness on the benchmark data itself
        xb = xt[:batch_rows]
        xs = scaler.transform(xb)
        p1_ref = clf.stage1_.predict_proba(xs)
        p1 = s1.forest.predict_proba(xs)
        ref_gated = predict_gated(pipe, xb)
        got_gated = bundle.predict(xb)
        results["exactness"] = {
            "stage1_max_abs_diff": float(np.max(np.abs(p1 - p1_ref))),
            "stage1_bitwise_equal_rows": float(np.mean(np.all(p1 == p1_ref, axis=1))),
            "stage1_argmax_agree": float(np.mean(p1.argmax(1) == p1_ref.argmax(1))),
            "gated_pred_agree": float(np.mean(got_gated[0] == ref_gated[0])),
            "gated_stage_agree": float(np.mean(got_gated[2] == ref_gated[2])),
            "stage2_share": float(np.mean(got_gated[2] == 2)),
        }

        # ---- one sample, in process
        say("timing one-sample stage 1 (compact) and scikit-learn")
        s1.forest.warmup()
        s2.forest.warmup()
        for i in range(200):  # warm caches and branch predictors like a running service
            s1.decide_one(xt[i])
        t_s1 = _timeit_us(lambda i: s1.decide_one(xt[i]), single_calls)
        t_forest = _timeit_us(lambda i: s1.forest.predict_proba_one(xs[i % batch_rows]),
                              single_calls)
        dec = [s1.decide_one(xt[i]) for i in range(single_calls)]
        t_s2 = _timeit_us(lambda i: s2.decide_one(dec[i].xs, dec[i].p1), single_calls)
        rf1 = clf.stage1_
        for i in range(5):
            rf1.predict_proba(xs[i : i + 1])
        t_sk = _timeit_us(lambda i: rf1.predict_proba(xs[i : i + 1]), sklearn_single_calls)
        fb = CompactForest.load(path / "stage1", "forest", backend="numpy")
        n_fb = max(20, single_calls // 50)
        t_fb = _timeit_us(lambda i: fb.predict_proba_one(xs[i]), n_fb)
        alternatives: dict[str, Any] = {}
        if NUMBA_AVAILABLE and s1.forest.leaf_ptr.shape[0] == 1:
            naive = _naive_kernel()
            f = s1.forest
            arrs = tuple(np.ascontiguousarray(a) for a in (f.feature, f.threshold, f.right,
                                                           f.kind))
            out = np.empty(f.n_classes)
            naive(xs[0], f.roots, *arrs, out)
            assert np.array_equal(out, f.predict_proba_one(xs[0]))
            t_naive = _timeit_us(lambda i: naive(xs[i % batch_rows], f.roots, *arrs, out),
                                 single_calls)
            alternatives["per_tree_branchy_loop_separate_arrays"] = _stats(t_naive)
        results["single"] = {
            "stage1_decide_one": _stats(t_s1),
            "stage1_forest_predict_proba_one": _stats(t_forest),
            "stage2_decide_one": _stats(t_s2),
            "sklearn_predict_proba_one_row": _stats(t_sk),
            "numpy_fallback_predict_proba_one": _stats(t_fb),
            "alternatives": alternatives,
        }

        # ---- batch of 10k rows
        say(f"timing a batch of {batch_rows} rows")
        s1.forest.predict_proba(xs[:100])
        b_compact = _best_of(lambda: s1.forest.predict_proba(xs), 3)
        b_sklearn = _best_of(lambda: rf1.predict_proba(xs), 3)
        b_fallback = _best_of(lambda: fb.predict_proba(xs), 1)
        results["batch"] = {
            "compact_us_per_row": round(b_compact / batch_rows * 1e6, 3),
            "sklearn_n_jobs_1_us_per_row": round(b_sklearn / batch_rows * 1e6, 3),
            "numpy_fallback_us_per_row": round(b_fallback / batch_rows * 1e6, 3),
        }

        # ---- memory of a separate stage-1 process
        if measure_rss:
            say("measuring RSS of a stage-1 process")
            results["rss"] = {
                "stage1_loop_process": _child_rss(path),
                "same_imports_no_model": _child_rss(None),
                "stage1_loop_process_numpy_fallback": _child_rss(path, no_numba=True),
                "same_imports_no_model_no_numba": _child_rss(None, no_numba=True),
            }
    results["loadavg_after"] = load_average()
    single, batch = results["single"], results["batch"]
    results.update({
        "stage1_single_median_us": single["stage1_decide_one"]["median_us"],
        "stage1_single_p99_us": single["stage1_decide_one"]["p99_us"],
        "sklearn_single_median_us": single["sklearn_predict_proba_one_row"]["median_us"],
        "speedup_single": round(single["sklearn_predict_proba_one_row"]["median_us"]
                                / single["stage1_decide_one"]["median_us"], 1),
        # The key name predates --batch-rows; kept for compatibility. batch_rows says how many
        # rows the batch really had.
        "batch_rows": batch_rows,
        "batch10k_us_per_row": batch["compact_us_per_row"],
        "sklearn_batch10k_us_per_row": batch["sklearn_n_jobs_1_us_per_row"],
        "speedup_batch": round(batch["sklearn_n_jobs_1_us_per_row"]
                               / batch["compact_us_per_row"], 2),
        "bundle_bytes": results["size"]["bundle_bytes"],
        "sklearn_pickle_bytes": results["size"]["sklearn_pickle_bytes"],
        "bundle_over_pickle": results["size"]["bundle_over_pickle"],
    })
    if measure_rss:
        results["stage1_process_rss_kB"] = results["rss"]["stage1_loop_process"]["VmRSS_kB"]
    return results


def summary(results: dict[str, Any]) -> str:
    """A short human-readable table of :func:`run`'s results."""
    s = results["single"]
    lines = [
        f"hexfault inference benchmark, {results['date_utc']}, {results['machine']['cpu']} "
        f"({results['machine']['cores']} cores), load {results['loadavg_before']}",
        f"  stage 1 decide_one      median {s['stage1_decide_one']['median_us']:9.1f} us  "
        f"p99 {s['stage1_decide_one']['p99_us']:9.1f} us",
        f"  scikit-learn one row    median "
        f"{s['sklearn_predict_proba_one_row']['median_us']:9.1f} us  "
        f"(x{results['speedup_single']} slower)",
        f"  stage 2 decide_one      median {s['stage2_decide_one']['median_us']:9.1f} us",
        f"  numpy fallback one row  median "
        f"{s['numpy_fallback_predict_proba_one']['median_us']:9.1f} us",
        f"  batch {results['config']['batch_rows']:<6d}          "
        f"{results['batch10k_us_per_row']:.2f} us/row vs "
        f"scikit-learn {results['sklearn_batch10k_us_per_row']:.2f} us/row "
        f"(x{results['speedup_batch']})",
        f"  bundle                  {results['bundle_bytes'] / 1e6:.1f} MB vs pickled forests "
        f"{results['sklearn_pickle_bytes'] / 1e6:.1f} MB ({results['bundle_over_pickle']:.1%})",
    ]
    for name, st in s.get("alternatives", {}).items():
        lines.append(f"  alternative: {name}  median {st['median_us']:.1f} us  "
                     f"p99 {st['p99_us']:.1f} us (forest only, no scaling)")
    if "rss" in results:
        r = results["rss"]
        lines.append(f"  stage-1 process RSS     {r['stage1_loop_process']['VmRSS_kB'] / 1024:.1f} "
                     f"MiB (same imports, no model: "
                     f"{r['same_imports_no_model']['VmRSS_kB'] / 1024:.1f} MiB)")
    e = results["exactness"]
    lines.append(f"  exactness               max |p - p_sklearn| = {e['stage1_max_abs_diff']:.1e}, "
                 f"gated predictions agree {e['gated_pred_agree']:.2%}")
    return "\n".join(lines)


def write_results(results: dict[str, Any], out: str | os.PathLike[str]) -> Path:
    """Write ``results`` as indented JSON to ``out`` (parents created)."""
    p = Path(out)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "w", encoding="utf-8") as fh:
        json.dump(results, fh, indent=2, sort_keys=False)
        fh.write("\n")
    return p


if __name__ == "__main__":
    # Only the RSS child is started this way (see _child_rss); users run `hexfault bench`.
    if len(sys.argv) == 4 and sys.argv[1] == "--rss-child":
        sys.exit(_rss_child_main(sys.argv[2], sys.argv[3] == "no-numba"))
    print("usage: hexfault bench inference --help", file=sys.stderr)
    sys.exit(2)
