"""Kernel and pipeline micro-benchmarks: ``rapid-app bench [NAME...]``.

A benchmark declares its sizes and, where one exists, a peer implementation (scipy,
OpenCV, numpy reference, Newton). For every size the runner builds the inputs once,
warms both up (so Warp compiles and caches first), synchronises the device around each
repeat, and reports the median and the spread (interquartile range) of the repeats, and
``ratio = peer median / ours median`` (> 1: ours is faster).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from typing import Callable

from ..device import synchronize


@dataclass
class Case:
    """One prepared size: ``run()`` is ours, ``peer()`` the comparison (or None).

    ``items`` (with its ``unit``, e.g. rays) is the work of one run, so the table can show
    a throughput (``items / median``, e.g. "1.2 G rays/s") and the JSON ``per_item_s``;
    the peer does ``peer_items`` of them (default: the same), and then ``ratio`` compares
    the time per item. ``peer_device`` is where the peer runs (its synchronisation), the
    CPU unless the peer is a GPU library."""

    size: str
    work: str
    run: Callable[[], object]
    peer: Callable[[], object] | None = None
    items: int | None = None
    unit: str = ""
    peer_device: str = "cpu"
    peer_items: int | None = None
    details: Callable[[], dict] | None = None  # extra figures after the runs (e.g. a time split)


@dataclass
class Benchmark:
    name: str
    description: str
    sizes: list[str]
    peer_name: str | None
    prepare: Callable[[str, str], Case]  # (size, device) -> Case
    quick_sizes: list[str] = field(default_factory=list)
    heavy: list[str] = field(default_factory=list)  # skipped on the CPU unless named with --size


REGISTRY: dict[str, Benchmark] = {}
# Named groups: ``rapid-app bench mapping`` runs all the mapping benchmarks.
GROUPS: dict[str, list[str]] = {"mapping": ["esdf", "esdf-incremental", "occupancy", "local-esdf", "local-fleet"],
                                "scenes-all": ["scenes", "voxelize"], "sensors": ["depth", "sgm", "stereo-sgm", "camera"],
                                "planner": ["local-replan", "gate", "global-plan"],
                                "sim": ["sim-fleet"], "generate": ["generate"], "dataset": ["dataset-load"]}


def expand(names: list[str]) -> list[str]:
    out: list[str] = []
    for n in names:
        for m in GROUPS.get(n, [n]):
            if m not in out:
                out.append(m)
    return out


def register(bench: Benchmark) -> Benchmark:
    REGISTRY[bench.name] = bench
    return bench


# Every module that registers benchmarks on import; the one place a new one is added.
CASE_MODULES = ("cases", "planner_cases", "sim_cases", "generate_cases", "dataset_cases")


def load_cases() -> dict[str, Benchmark]:
    """Import every case module in CASE_MODULES (each registers its benchmarks) and return
    REGISTRY. The CLI's ``--list`` and name checks and :func:`run_benchmarks` both call
    this, so they see the same benchmarks. Imports are cached: calling it twice is free."""
    import importlib

    for m in CASE_MODULES:
        importlib.import_module(f"{__name__}.{m}")
    return REGISTRY


def _time(fn, device: str, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        synchronize(device)
        t0 = time.perf_counter()
        fn()
        synchronize(device)
        out.append(time.perf_counter() - t0)
    return out


def _stats(ts: list[float]) -> dict:
    q = statistics.quantiles(ts, n=4) if len(ts) >= 2 else [ts[0]] * 3
    return {"median_s": statistics.median(ts), "iqr_s": q[2] - q[0], "min_s": min(ts), "repeats": len(ts)}


# The run's --config file and --set overrides, for the benchmarks whose work a config
# drives (global-plan, generate): bench_config() applies them under the size's own settings.
_RUN_CONFIG: tuple = (None, ())


def bench_config(extra=()):
    """The run's config (packaged default, --config, --set) with a benchmark's own
    overrides ``extra`` (KEY=VALUE strings, which define its size) on top."""
    from ..config import load_config

    path, over = _RUN_CONFIG
    return load_config(path, [*over, *extra])


def run_benchmarks(names: list[str], device: str, *, repeats: int = 5, warmup: int = 1, quick: bool = False,
                   sizes: list[str] | None = None, peer: bool = True, config_path=None,
                   overrides=()) -> list[dict]:
    """Run the named benchmarks; returns one result row per (benchmark, size).
    config_path and overrides: the config the config-driven benchmarks start from."""
    global _RUN_CONFIG
    load_cases()
    _RUN_CONFIG = (config_path, tuple(overrides))

    rows = []
    for name in names:
        bench = REGISTRY[name]
        use = [s for s in sizes if s in bench.sizes] if sizes else \
            (bench.quick_sizes if quick and bench.quick_sizes else bench.sizes)
        for size in use:
            if device == "cpu" and size in bench.heavy and not (sizes and size in sizes):
                rows.append({"benchmark": name, "device": device, "size": size, "skipped": "heavy on the CPU; "
                             "name it with --size to run it"})
                continue
            case = bench.prepare(size, device)
            for _ in range(warmup):
                case.run()
            ours = _stats(_time(case.run, device, repeats))
            row = {"benchmark": name, "device": device, "size": size, "work": case.work, **ours,
                   "peer": bench.peer_name if (peer and case.peer) else None}
            if case.items:
                row.update(items=case.items, unit=case.unit, throughput=case.items / ours["median_s"],
                           per_item_s=ours["median_s"] / case.items)
            if case.details is not None:
                row["details"] = case.details()
            if peer and case.peer is not None:
                for _ in range(warmup):
                    case.peer()
                p = _stats(_time(case.peer, case.peer_device, repeats))
                share = case.peer_items / case.items if (case.items and case.peer_items) else 1.0
                row.update(peer_device=case.peer_device, peer_median_s=p["median_s"], peer_iqr_s=p["iqr_s"],
                           ratio=p["median_s"] / share / ours["median_s"])
                if case.items:
                    row.update(peer_items=case.peer_items or case.items,
                               peer_throughput=(case.peer_items or case.items) / p["median_s"])
            rows.append(row)
    return rows


def format_rate(per_s: float, unit: str) -> str:
    """Throughput with an SI prefix: 1.23e9 rays/s -> '1.23 G rays/s'."""
    for scale, prefix in ((1e9, "G "), (1e6, "M "), (1e3, "k ")):
        if per_s >= scale:
            return f"{per_s / scale:.3g} {prefix}{unit or 'items'}/s"
    return f"{per_s:.3g} {unit or 'items'}/s"


def format_table(rows: list[dict]) -> str:
    head = ["benchmark", "device", "size", "median", "iqr", "throughput", "peer", "peer median", "peer throughput",
            "ratio"]
    lines = []
    for r in rows:
        if "skipped" in r:
            lines.append([r["benchmark"], r["device"], r["size"], "skipped"] + ["-"] * 6)
            continue
        lines.append([r["benchmark"], r["device"], r["size"], f"{r['median_s'] * 1e3:.2f} ms", f"{r['iqr_s'] * 1e3:.2f} ms",
                      format_rate(r["throughput"], r["unit"]) if "throughput" in r else "-",
                      r.get("peer") or "-",
                      f"{r['peer_median_s'] * 1e3:.2f} ms" if "peer_median_s" in r else "-",
                      format_rate(r["peer_throughput"], r["unit"]) if "peer_throughput" in r else "-",
                      f"{r['ratio']:.2f}x" if "ratio" in r else "-"])
    w = [max(len(h), *(len(x[i]) for x in lines)) if lines else len(h) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w[i]) for i, h in enumerate(head)), "  ".join("-" * v for v in w)]
    out += ["  ".join(x[i].ljust(w[i]) for i in range(len(head))) for x in lines]
    for r in rows:
        if r.get("details"):
            out.append(f"{r['benchmark']} {r['size']}: " + ", ".join(
                f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in r["details"].items()))
    return "\n".join(out)
