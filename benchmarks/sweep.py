"""Benchmark of the robustness sweep (issue 9, "Speed"): linear samples at three operating
points, 1 -> 2 worker scaling, nonlinear 60 s withdrawals; prints a table and writes it with
the README section text to a Markdown file.

Run from the repository root (2 cores; the machine should be otherwise idle for clean
numbers)::

    .venv/bin/python benchmarks/sweep.py                      # 10 000 linear, 1 000 nonlinear
    .venv/bin/python benchmarks/sweep.py --linear 2000 --nonlinear 100 --scaling 500
    .venv/bin/python benchmarks/sweep.py --compare-cpu 40       # single vs batch form, CPU

Each measurement starts its own ``LocalCluster`` (processes, one thread each, loopback) and
times ``nanoctl.sweeps.run`` against it, so cluster start-up is reported apart. The linear
evaluator is ``analyze`` (``nanoctl.analyze`` at free_space, contact, adhesion_limit) when this
nanoctl has it, else ``blocks`` (said in the table).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "analyses" / "robustness.toml"
WITHDRAWAL = ROOT / "analyses" / "withdrawal.toml"


def _spec(evaluator: str, samples: int, chunk: int, verify: bool) -> Any:
    from nanoctl.sweeps import spec_from_dict

    data = tomllib.loads(SPEC.read_text())
    data["sweep"].update(evaluator=evaluator, samples=samples, chunk_size=chunk)
    if evaluator != "analyze":
        data["sweep"].pop("record", None)
        data["thresholds"] = [
            {"name": "resonance", "quantity": "cantilever.f_r_hz", "min": 20000.0}
        ]
    if verify:
        data["verify"] = {"scenarios": [str(WITHDRAWAL)]}
        data["thresholds"].append(
            {"name": "withdrawal completes", "quantity": "verify.withdrawal.ok", "min": 1.0}
        )
    return spec_from_dict(data, source=SPEC)


def _linear_evaluator() -> str:
    import nanoctl

    try:
        nanoctl.analyze  # noqa: B018 - probe: lazily exported once the chain analysis exists
    except AttributeError:
        return "blocks"
    return "analyze"


README = """\
## Robustness sweeps over tolerances (Dask)

How likely is the chain to keep its margins when the cantilever is anywhere from 0.7 to
1.3 um thick, the EVM components are within their tolerances, the humidity, the tip, the
user and the RTWS rate vary? `analyses/robustness.toml` says which parameters vary and how,
and which thresholds must hold; the sweep samples it, runs the linear analysis
(`nanoctl.analyze`) of each sample at the named operating points on a Dask cluster, and
reports the probability of meeting each threshold with a confidence interval, the worst
samples, and which parameters drive the failures.

```
nanoctl sweep analyses/robustness.toml --out reports/robustness            # local, 1 worker/core
nanoctl sweep analyses/robustness.toml --samples 10000 --workers 2 --resume --out runs/r1
nanoctl sweep analyses/robustness.toml --scheduler tcp://scheduler:8786 --out runs/r2
```

In Python: `nanoctl.sweeps.run("analyses/robustness.toml", out_dir="runs/r1", samples=10000,
workers=2, scheduler=None, resume=False, progress=True)` returns a frozen `SweepResult`
(paths, counts, `summary` with the probabilities, rankings and worst samples).

**Spec.** `[distributions."block.field"]` over any parameter of `ChainParams`
(`kind = "uniform" | "normal" | "log_uniform" | "discrete"`; `rel`/`rel_std` give
tolerances relative to the nominal; a normal is truncated at `low`/`high`, else at
+-6 sigma), plus derived quantities: `cantilever.thickness_m` (and the other geometry fields)
drives k, m and b through the paper's identification relations (eqs. 4-7, scaled so the
nominal geometry gives the measured 0.21 N/m and 24.3 kHz), `cantilever.quality_factor`
and `cantilever.resonance_hz` drive m and b, and `environment.relative_humidity` sets the
meniscus height to the Kelvin radius of water, d = gamma V_m / (R T ln(1/RH))
(Israelachvili, *Intermolecular and Surface Forces*, sec. 17.7). `[[thresholds]]` name
result paths of `ChainAnalysis.to_dict()` (the quantities the CI check reads; `*` expands
over operating points) with `min` or `max`. `[verify] scenarios = [...]` adds the nonlinear
simulation of each sample. A bad entry (negative width, unknown parameter, a range that makes
a mass negative or a gap invalid, a parameter set twice, a threshold on a quantity that does
not exist) is an error naming the entry before any work is sent out.

**Outputs** (`--out DIR`): `samples.csv` (one row per sample: index, status, sampled and
derived parameters, result quantities; CSV so that pandas and polars read it without pyarrow,
floats written round-trip exact), `summary.json` and `summary.md` (probabilities with Wilson
and Clopper-Pearson 95 % intervals, Spearman rank correlations of every parameter with each
margin and with failure, worst samples), `figures/` (histograms, scatter of the top
parameters against each quantity), `sweep.json` (the spec and its digest) and `chunks/`.

**Reproducible and resumable.** Sample i draws from `SeedSequence(seed, spawn_key=(i,))`:
the table is byte-for-byte the same for any number of workers or chunk size. Each chunk of
samples is written atomically (temporary file + `os.replace`) as soon as it finishes;
`--resume` keeps finished chunks and computes the rest (also to extend a sweep to more
samples). A worker that dies mid-sweep has its tasks rerun elsewhere; every sample is
present once.

**On a cluster.** Workers need only nanoctl installed (same version); they return rows to
the client, which writes every file, so no shared file system is needed. With an HPC batch
scheduler through dask-jobqueue:

```python
from dask_jobqueue import SLURMCluster          # or PBSCluster, SGECluster, LSFCluster
import nanoctl.sweeps

cluster = SLURMCluster(cores=1, processes=1, memory="2GB", walltime="02:00:00",
                       python="/path/to/venv/bin/python")
cluster.scale(jobs=64)                           # 64 one-core workers
nanoctl.sweeps.run("analyses/robustness.toml", out_dir="runs/slurm", samples=100_000,
                  scheduler=cluster.scheduler_address, progress=True)
```

or by hand: `dask scheduler` on the login node, `dask worker tcp://login:8786 --nworkers 1
--nthreads 1` in each batch job, then `nanoctl sweep ... --scheduler tcp://login:8786`. On
Kubernetes, the Dask operator (`dask_kubernetes.operator.KubeCluster(name="nanoctl",
image=<an image with nanoctl installed>, n_workers=32)`, then `scheduler=cluster.scheduler_address`)
or the `dask/dask` Helm chart with the scheduler port forwarded (`kubectl port-forward
svc/dask-scheduler 8786` and `--scheduler tcp://localhost:8786`).

**Speed** (`benchmarks/sweep.py`, {host}):

{table}

1 -> 2 worker speed-up of the evaluation: {speedup:.2f}x.
{notes}"""


def _warm(spec: Any) -> float:
    """Import nanoctl and evaluate sample 0 (numba compilation, caches); returns seconds."""
    from nanoctl.sweeps import evaluate_sample

    t0 = time.perf_counter()
    evaluate_sample(spec, 0, ())
    return time.perf_counter() - t0


def _timed_sweep(spec: Any, workers: int) -> dict[str, float]:
    from distributed import Client

    from nanoctl.sweeps import local_cluster, run

    t0 = time.perf_counter()
    with local_cluster(workers) as cluster:
        with Client(cluster) as client:
            client.run(_warm, spec)
        _warm(spec)
        t_start = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            res = run(
                spec,
                out_dir=Path(tmp) / "out",
                scheduler=cluster.scheduler_address,
                progress=sys.stderr.isatty(),
            )
    return {
        "samples": spec.samples,
        "workers": workers,
        "startup_s": t_start,
        "wall_s": res.wall_time_s,
        "compute_s": res.compute_wall_s,
        "per_sample_worker_ms": 1e3 * res.compute_wall_s * workers / spec.samples,
        "cpu_per_sample_ms": 1e3 * res.evaluation_cpu_s / spec.samples,
        "errors": res.n_errors,
    }


def _chunk_cpu(spec: Any, quantities: tuple[str, ...], start: int, n: int, batch: bool) -> float:
    """CPU seconds per sample of one chunk task in this process, batch or single form."""
    import nanoctl.sweeps.evaluate as ev
    from nanoctl.sweeps.engine import _evaluate_chunk

    f = ev.evaluate_analyze
    saved = f.__dict__.pop("evaluate_batch", None)
    try:
        if batch and saved is not None:
            f.evaluate_batch = saved  # type: ignore[attr-defined]
        _rows, _wall, cpu = _evaluate_chunk(spec, quantities, start, start + n)
    finally:
        if saved is not None:
            f.evaluate_batch = saved  # type: ignore[attr-defined]
    return cpu / n


def compare_cpu(n: int, repeats: int = 2) -> dict[str, float]:
    """CPU per sample (s) of the single and the batch form of ``analyze`` on the same chunk
    of ``n`` samples, interleaved in one process, best of ``repeats`` (load-robust: both
    sides see the same machine)."""
    from nanoctl.sweeps.engine import _plan

    spec = _spec("analyze", max(n, 1), n, False)
    quantities = _plan(spec)[2]
    _chunk_cpu(spec, quantities, 9000, 3, True)  # warm-up: imports, cvxpy compilation
    best = {"single": float("inf"), "batch": float("inf")}
    for _ in range(repeats):
        for form in ("single", "batch"):
            best[form] = min(best[form], _chunk_cpu(spec, quantities, 100, n, form == "batch"))
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--linear", type=int, default=10000, help="linear samples (2 workers)")
    ap.add_argument("--scaling", type=int, default=1000, help="samples of the 1 vs 2 run")
    ap.add_argument("--nonlinear", type=int, default=1000, help="withdrawal samples")
    ap.add_argument("--evaluator", default=None, help="linear evaluator (default: auto)")
    ap.add_argument("--note", action="append", default=[], help="a line under the table")
    ap.add_argument(
        "--readme",
        default="/work/briefs/out/sweep_readme.md",
        help="Markdown output (table + README text)",
    )
    ap.add_argument(
        "--compare-cpu",
        type=int,
        default=0,
        metavar="N",
        help="only compare the CPU per sample of the single and batch forms on N samples",
    )
    a = ap.parse_args(argv)
    if a.compare_cpu:
        best = compare_cpu(a.compare_cpu)
        print(
            f"CPU per sample, {a.compare_cpu} samples, best of 2, load average "
            f"{os.getloadavg()[0]:.1f}: single form {1e3 * best['single']:.1f} ms, batch form "
            f"{1e3 * best['batch']:.1f} ms ({best['single'] / best['batch']:.2f}x)"
        )
        return 0
    ev = a.evaluator or _linear_evaluator()
    load0 = os.getloadavg()[0]
    rows: list[tuple[str, dict[str, float]]] = []
    if a.scaling:
        for w in (1, 2):
            r = _timed_sweep(_spec(ev, a.scaling, 25, False), w)
            rows.append((f"linear ({ev}), 3 points, scaling", r))
            print(rows[-1], flush=True)
    if a.linear:
        r = _timed_sweep(_spec(ev, a.linear, 50, False), 2)
        rows.append((f"linear ({ev}), 3 points", r))
        print(rows[-1], flush=True)
    if a.nonlinear:
        r = _timed_sweep(_spec("blocks", a.nonlinear, 5, True), 2)
        rows.append(("nonlinear 60 s withdrawal", r))
        print(rows[-1], flush=True)
    scal = [r for n, r in rows if n.endswith("scaling")]
    speedup = (scal[0]["compute_s"] / scal[1]["compute_s"]) if len(scal) == 2 else float("nan")
    lines = [
        "| run | samples | workers | cluster start + warm-up (s) | run() wall (s) | "
        "evaluation wall (s) | wall per sample per worker (ms) | CPU per sample (ms) | "
        "errors |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows:
        lines.append(
            f"| {name} | {r['samples']} | {r['workers']} | {r['startup_s']:.1f} | "
            f"{r['wall_s']:.1f} | {r['compute_s']:.1f} | {r['per_sample_worker_ms']:.1f} | "
            f"{r['cpu_per_sample_ms']:.1f} | "
            f"{r['errors']} |"
        )
    table = "\n".join(lines)
    print(table)
    print(f"1 -> 2 worker speed-up: {speedup:.2f}x")
    host = (
        f"{os.cpu_count()} cores, load average {load0:.1f} at the start and "
        f"{os.getloadavg()[0]:.1f} at the end"
    )
    proj = []
    for name, r in rows:
        target = 10000 if name.startswith("linear") else 1000
        if not name.endswith("scaling"):
            proj.append(
                f"{name}: {target} samples on 2 otherwise idle cores would take about "
                f"{target * r['cpu_per_sample_ms'] / 2e3:.0f} s "
                f"(CPU {r['cpu_per_sample_ms']:.0f} ms per sample, perfect 2-way scaling)"
            )
    for line in proj:
        print(line)
    notes = "\n".join(f"- {n}" for n in [*proj, *a.note])
    Path(a.readme).parent.mkdir(parents=True, exist_ok=True)
    Path(a.readme).write_text(
        README.format(
            host=host, table=table, speedup=speedup, notes=("\n" + notes + "\n") if notes else ""
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
