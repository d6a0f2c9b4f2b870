"""``rapid-app``: command-line entry point.

Commands: ``generate``, ``merge``, ``info``, ``scenes``, ``config show``, ``bench``, ``view``. Exit codes: 0 success,
2 bad input (argument, config value, unwritable output), 1 unexpected failure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from .config import FAMILIES, ConfigError, dump_yaml, load_config, preset_path, to_dict

EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """Bad input found after argument parsing (exit 2)."""


def _common(p: argparse.ArgumentParser, device: bool = True):
    p.add_argument("--config", metavar="FILE", help="YAML config applied on top of the packaged default")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
                   help="override one config value, e.g. --set scenes.trap_share=0.2 (repeatable)")
    if device:
        p.add_argument("--device", metavar="DEV", default=None,
                       help="auto | cpu | cuda:N (default: the config's device, 'auto': CUDA when present)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rapid-app",
        description="RAPID expert-data engine: procedural worlds, Warp kernels and expert datasets for "
                    "vision-based quadrotor navigation.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    ge = sub.add_parser("generate", help="generate the expert dataset (resumable)",
                        description="Fly the expert through procedurally generated maps with the controller in "
                                    "the loop and write HDF5 shards with a Parquet index. Running it again on the "
                                    "same directory resumes.")
    ge.add_argument("--out", default=None, metavar="DIR", help="dataset directory (default: config generate.out)")
    ge.add_argument("--maps", type=int, default=None, help="number of maps (default: config scenes.num_maps)")
    ge.add_argument("--family", action="append", choices=FAMILIES, metavar="FAMILY",
                    help="restrict to these families (repeatable; default: all, Table 10 shares)")
    ge.add_argument("--max-episodes", type=int, default=None, help="stop after this many committed episodes")
    ge.add_argument("--seed", type=int, default=None, help="run seed: which maps (default: config scenes.seed)")
    ge.add_argument("--part", default=None, metavar="K/N",
                    help="fly part K of N of the work plan (K = 0..N-1, one run per GPU or node, each into its own "
                         "--out); rapid-app merge joins the parts into the dataset one run would write")
    ge.add_argument("--drones", type=int, default=None,
                    help="drones in flight at once (default: config generate.drones; consecutive maps' episodes "
                         "share fleets of at most this many)")
    ge.add_argument("--preset", choices=["quick", "full"], default="quick",
                    help="quick (default): one map per family, one episode each, analytic 160x120 depth, minutes "
                         "on a CPU; full: the spec's scale and 640x480 stereo SGM (a GPU job). --config and --set "
                         "apply on top")
    _common(ge)

    sc = sub.add_parser("scenes", help="generate scenes; write the registry and top-down PNGs",
                        description="Generate procedural scenes from (family, seed), append them to "
                                    "DIR/scene_registry.json and write one top-down picture per scene.")
    sc.add_argument("--family", action="append", choices=FAMILIES, metavar="FAMILY",
                    help=f"scene family (repeatable; default: all ten). One of: {', '.join(FAMILIES)}")
    sc.add_argument("--seed", type=int, default=None, help="first seed (default: config scenes.seed)")
    sc.add_argument("--count", type=int, default=1, help="scenes per family, seeds seed..seed+count-1")
    sc.add_argument("--out", default="rapid_scenes", metavar="DIR", help="output directory (default: rapid_scenes)")
    sc.add_argument("--density", type=float, default=None,
                    help="obstacle density override, obstacles per 100 m^2 (default: U(Table 3 range))")
    sc.add_argument("--trap", choices=["none", "corridor", "cul_de_sac", "s_curve"], default=None,
                    help="force a hard trap kind (default: by seed, share scenes.trap_share)")
    sc.add_argument("--pixels", type=int, default=800, help="top-down picture size (px)")
    sc.add_argument("--no-picture", action="store_true", help="registry entries only")
    _common(sc)

    cf = sub.add_parser("config", help="configuration tools", description="Configuration tools.")
    cfs = cf.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = cfs.add_parser("show", help="print the effective config", description="Print the effective config "
                          "(packaged default, then --config, then --set).")
    show.add_argument("--format", choices=["yaml", "json"], default="yaml")
    _common(show, device=False)

    bn = sub.add_parser("bench", help="kernel micro-benchmarks", description="Run benchmarks: device, sizes, "
                        "median and spread of repeats, and the ratio to the peer (peer median / ours).")
    bn.add_argument("names", nargs="*", metavar="NAME", help="benchmarks to run (default: all; --list shows them)")
    bn.add_argument("--list", action="store_true", help="list benchmarks and their sizes")
    bn.add_argument("--size", action="append", default=None, help="run only this size (repeatable)")
    bn.add_argument("--repeats", type=int, default=5)
    bn.add_argument("--warmup", type=int, default=1)
    bn.add_argument("--quick", action="store_true", help="smallest sizes only")
    bn.add_argument("--no-peer", action="store_true", help="skip the peer implementations")
    bn.add_argument("--format", choices=["table", "json"], default="table")
    _common(bn)

    mg = sub.add_parser("merge", help="join the datasets of generate --part K/N runs into one",
                        description="Join the directories of finished generate --part K/N runs of one config into "
                                    "the dataset a single run writes (shards hard-linked where possible). OUT must "
                                    "be new or empty; nothing is written when a check fails.")
    mg.add_argument("out", metavar="OUT", help="the merged dataset's directory (new or empty)")
    mg.add_argument("parts", nargs="+", metavar="PART_DIR", help="the parts' dataset directories")

    inf = sub.add_parser("info", help="a dataset's contents and integrity",
                         description="Print a dataset's statistics (episodes, outcomes, families, difficulty, "
                                     "rejections) and check that every indexed shard holds what the index says. "
                                     "Exit 2 when a check fails.")
    inf.add_argument("dataset", metavar="DATASET_DIR")
    inf.add_argument("--verify", action="store_true",
                     help="also read every episode and check it against the schema (reads the whole dataset)")
    inf.add_argument("--report", action="store_true",
                     help="the quality scorecard of spec 9.4.1 and the dataset checks of 9.3 (reads every episode's "
                          "time stamps and QC flags)")
    inf.add_argument("--format", choices=["text", "json"], default="text")

    vw = sub.add_parser("view", help="web viewer of a dataset or a scene (Viser; the 'viewer' extra)",
                        description="Serve a Viser web viewer of a dataset (scenes, privileged ESDF and rolling "
                                    "local ESDF slices, trajectories by homotopy class, episode replay with the "
                                    "depth camera) or, with --scene/--seed, of one scene. Binds 127.0.0.1 unless "
                                    "--host says otherwise, prints the URL, runs until Ctrl-C.")
    vw.add_argument("dataset", nargs="?", metavar="DATASET_DIR", help="dataset directory (from rapid-app generate)")
    vw.add_argument("--scene", choices=FAMILIES, metavar="FAMILY", default=None,
                    help=f"show one scene without a dataset: its family, one of {', '.join(FAMILIES)}")
    vw.add_argument("--seed", type=int, default=None, help="scene seed with --scene (default: config scenes.seed)")
    vw.add_argument("--episode", default=None, metavar="ID", help="episode to open first (default: the first listed)")
    vw.add_argument("--host", default="127.0.0.1",
                    help="address to bind (default 127.0.0.1, this machine only; 0.0.0.0 exposes it to the network)")
    vw.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken; 0: any)")
    _common(vw)
    return parser


def _writable_dir(path: str) -> Path:
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=p, prefix=".write-test-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise UsageError(f"output directory {path!r} is not writable: {e.strerror or e}") from None
    return p


def _device(args, cfg) -> str:
    from .device import resolve_device

    return resolve_device(args.device or cfg.device)


def cmd_scenes(args) -> int:
    cfg = load_config(args.config, args.overrides)
    if args.count < 1:
        raise UsageError(f"--count: {args.count} must be >= 1")
    if args.pixels < 64 or args.pixels > 8192:
        raise UsageError(f"--pixels: {args.pixels} must be in [64, 8192]")
    seed0 = cfg.scenes.seed if args.seed is None else args.seed
    if seed0 < 0:
        raise UsageError(f"--seed: {seed0} must be >= 0")
    if args.density is not None and not (0.0 <= args.density <= 200.0):
        raise UsageError(f"--density: {args.density} is not allowed; obstacles per 100 m^2 must be in [0, 200]")
    device = _device(args, cfg)
    out = _writable_dir(args.out)
    import numpy as np

    from .scenes import generate_scene
    from .scenes.registry import add_entries, read_registry

    families = args.family or list(FAMILIES)
    registry = out / "scene_registry.json"
    try:  # fail before any work when the registry there is not ours
        read_registry(registry)
    except ValueError as e:
        raise UsageError(str(e)) from None
    entries = []
    for fam in families:
        for seed in range(seed0, seed0 + args.count):
            t0 = time.perf_counter()
            scene = generate_scene(fam, seed, cfg.scenes, density=args.density, trap=args.trap)
            entry = scene.registry_entry()
            msg = (f"{entry['scene_id']}: {entry['num_obstacles']} obstacles ({scene.density:.1f}/100 m^2), "
                   f"{entry['num_primitives']} primitives, hash {scene.scene_hash}"
                   + (f", trap {scene.trap['kind']}" if scene.trap else ""))
            if not args.no_picture:
                import cv2

                from .scenes.render import topdown_image
                from .scenes.startgoal import sample_start_goal

                rng = np.random.default_rng(np.random.SeedSequence([FAMILIES.index(fam), seed, 7]))
                start, goal = sample_start_goal(scene, rng, cfg.scenes, device=device)
                entry["example_start_goal"] = [np.round(start, 3).tolist(), np.round(goal, 3).tolist()]
                img = topdown_image(scene, pixels=args.pixels, device=device, start=start, goal=goal)
                png = out / f"{entry['scene_id']}.png"
                tmp = out / f".{entry['scene_id']}.tmp.png"
                if not cv2.imwrite(str(tmp), img):
                    raise UsageError(f"cannot write {str(png)!r}")
                os.replace(tmp, png)
                entry["picture"] = png.name
                msg += f" -> {png}"
            entries.append(entry)
            print(f"{msg}  [{time.perf_counter() - t0:.1f} s]", flush=True)
    add_entries(registry, entries)
    print(f"registry: {registry} ({len(entries)} scene(s) on {device})")
    return 0


def cmd_config(args) -> int:
    cfg = load_config(args.config, args.overrides)
    if args.format == "json":
        print(json.dumps(to_dict(cfg), indent=1))
    else:
        print(dump_yaml(cfg), end="")
    return 0


def cmd_generate(args) -> int:
    from .dataset.writer import DatasetError
    from .pipeline.run import generate

    over = list(args.overrides)
    # (flag, value, smallest allowed, config key) of the integer shortcuts
    for flag, value, low, key in (("--maps", args.maps, 1, "scenes.num_maps"),
                                  ("--max-episodes", args.max_episodes, 0, "generate.max_episodes"),
                                  ("--seed", args.seed, 0, "scenes.seed"),
                                  ("--drones", args.drones, 1, "generate.drones")):
        if value is not None:
            if value < low:
                raise UsageError(f"{flag}: {value} must be >= {low}")
            over.append(f"{key}={value}")
    if args.family:
        over.append(f"generate.families=[{','.join(args.family)}]")
    if args.part is not None:
        k, _, n = args.part.partition("/")
        if not (k.isdigit() and n.isdigit() and int(n) >= 1 and int(k) < int(n)):
            raise UsageError(f"--part: {args.part!r} is not K/N with 0 <= K < N (e.g. --part 0/4)")
        over += [f"generate.part_index={int(k)}", f"generate.part_count={int(n)}"]
    cfg = load_config(args.config, over, layers=[preset_path("generate_quick")] if args.preset == "quick" else [])
    bad = [f for f in cfg.generate.families if f not in FAMILIES]
    if bad:
        raise UsageError(f"generate.families: unknown {bad}; families: {', '.join(FAMILIES)}")
    out = args.out or cfg.generate.out
    _writable_dir(out)
    device = _device(args, cfg)
    try:
        generate(cfg, device=device, out=out)
    except DatasetError as e:
        raise UsageError(str(e)) from None
    except OSError as e:  # full disk, lost permissions: finished shards are untouched
        import errno

        hint = (" once there is space (a fleet's scratch records need up to generate.drones x timeout steps x ~105 "
                "kB; fewer drones need less)") if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) else ""
        print(f"rapid-app: error: cannot write the dataset in {out!r}: {e.strerror or e}; finished shards are intact "
              f"and running the same command again resumes{hint}", file=sys.stderr, flush=True)
        # Leave at once: with the disk still full, library teardown (HDF5 closing its
        # handles) can itself fail and crash, and everything on disk is already consistent.
        sys.stdout.flush()
        os._exit(EXIT_BAD_INPUT)
    return 0


def cmd_bench(args) -> int:
    from .bench import GROUPS, expand, format_table, load_cases, run_benchmarks

    REGISTRY = load_cases()

    if args.list:
        for b in REGISTRY.values():
            print(f"{b.name:17s} {b.description}\n{'':17s} sizes: {', '.join(b.sizes)}; peer: {b.peer_name or '-'}")
        for g, members in GROUPS.items():
            print(f"{g:17s} group: {', '.join(members)}")
        return 0
    for n in args.names:
        if n not in REGISTRY and n not in GROUPS:
            raise UsageError(f"unknown benchmark {n!r}; benchmarks: {', '.join(REGISTRY)}; groups: {', '.join(GROUPS)}")
    names = expand(args.names) if args.names else list(REGISTRY)
    if args.repeats < 1 or args.warmup < 0:
        raise UsageError("--repeats must be >= 1 and --warmup >= 0")
    if args.size:
        # A size applies to the named benchmarks that have it; one that none has is an error.
        for size in args.size:
            if not any(size in REGISTRY[n].sizes for n in names):
                known = "; ".join(f"{n}: {', '.join(REGISTRY[n].sizes)}" for n in names)
                raise UsageError(f"unknown size {size!r}; sizes: {known}")
    cfg = load_config(args.config, args.overrides)
    device = _device(args, cfg)
    rows = run_benchmarks(names, device, repeats=args.repeats, warmup=args.warmup, quick=args.quick,
                          sizes=args.size, peer=not args.no_peer, config_path=args.config, overrides=args.overrides)
    if args.format == "json":
        print(json.dumps({"device": device, "device_name": _device_name(device), "config": args.config,
                          "overrides": list(args.overrides), "results": rows}, indent=1))
    else:
        print(f"device: {device} ({_device_name(device)})")
        print(format_table(rows))
    return 0


def cmd_view(args) -> int:
    from .viewer import have_viser

    if (args.dataset is None) == (args.scene is None):
        raise UsageError("give a DATASET_DIR or --scene FAMILY [--seed N], not both" if args.dataset
                         else "give a DATASET_DIR or --scene FAMILY [--seed N]")
    if args.seed is not None and args.scene is None:
        raise UsageError("--seed goes with --scene (a dataset's maps are chosen in the viewer)")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port: {args.port} must be in [0, 65535]")
    ds = None
    if args.dataset is not None:
        from .dataset import DatasetError, open_dataset

        try:
            ds = open_dataset(args.dataset)
        except DatasetError as e:
            raise UsageError(str(e)) from None
        if args.episode is not None and args.episode not in ds._by_id:
            raise UsageError(f"--episode: {args.episode} is not in {args.dataset}")
        # The scenes are rebuilt with the config the dataset was generated with.
        gen_cfg = ds.root / "metadata" / "generation_config.yaml"
        cfg = load_config(str(gen_cfg) if gen_cfg.exists() else args.config, args.overrides)
    else:
        cfg = load_config(args.config, args.overrides)
    seed = cfg.scenes.seed if args.seed is None else args.seed
    if seed < 0:
        raise UsageError(f"--seed: {seed} must be >= 0")
    if not have_viser():
        raise UsageError("the viewer needs viser: pip install 'rapid-expert-data[viewer]' (or pip install viser)")
    device = _device(args, cfg)
    from .viewer import Viewer

    v = Viewer(cfg=cfg, dataset=ds, scene=None if ds is not None else (args.scene, seed), device=device,
               host=args.host, port=args.port)
    if args.episode is not None:
        v.select_episode(args.episode)
    print(f"rapid-app view: {v.url}  (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    finally:
        v.stop()


def _device_name(device: str) -> str:
    import warp as wp

    try:
        return str(wp.get_device(device).name)
    except Exception:  # noqa: BLE001 - a name is only decoration
        return device


def cmd_info(args) -> int:
    from .dataset.reader import Dataset
    from .dataset.writer import DatasetError

    try:
        ds = Dataset(args.dataset)
        stats = json.loads((ds.root / "metadata" / "dataset_stats.json").read_text())
    except DatasetError as e:
        raise UsageError(str(e)) from None
    except (OSError, ValueError) as e:
        raise UsageError(f"{args.dataset}: metadata/dataset_stats.json is unreadable ({e})") from None
    from .pipeline.run import read_devices

    try:
        devices = read_devices(ds.root)
    except DatasetError as e:
        raise UsageError(str(e)) from None
    problems = ds.check_shards()
    if args.verify and not problems:
        problems = ds.verify()
    p = ds.info
    report = None
    if args.report and not problems:
        from .dataset.report import quality_report

        report = quality_report(ds)
    if args.format == "json":
        print(json.dumps({"dataset": str(ds.root), "schema": p, "stats": stats, "problems": problems,
                          "devices": devices, "verified": bool(args.verify), "report": report}, indent=1))
    else:
        n = stats["episodes"]
        print(f"{ds.root}: {n} episodes in {stats['shards']} shards, {stats['steps']} steps, "
              f"{stats['bytes'] / 1e9:.2f} GB ({p['compression']}; K {p['K']}, depth {p['depth_size']}, "
              f"BEV {p['bev_size'] if p['with_bev'] else 'off'})")
        if n:
            print(f"  successful {stats['successful']} ({stats['successful'] / n:.1%}); mean duration "
                  f"{stats['mean_duration_s']:.1f} s, mean difficulty {stats['mean_difficulty']:.2f}; moving obstacles "
                  f"{stats['with_moving_obstacles']}, wind {stats['with_wind']}")
        if devices:
            print(f"  flown on: {'; '.join(devices)}" + (" (mixed kinds: the same config gives the same episodes only "
                                                         "on one)" if len(devices) > 1 else ""))
        for key, title in (("by_family", "families"), ("by_terminal_reason", "terminal"),
                           ("rejected_by_reason", "rejected")):
            if stats.get(key):
                print(f"  {title}: " + ", ".join(f"{k} {v}" for k, v in stats[key].items()))
        for msg in problems:
            print(f"  problem: {msg}")
        what = "every episode read and checked against the schema" if args.verify else \
            "shards hold what the index lists (--verify reads every episode)"
        print(f"  {'FAILED' if problems else 'ok'}: {what}")
        if report is not None:
            from .dataset.report import format_report

            print(format_report(report))
    return EXIT_BAD_INPUT if problems else 0


def cmd_merge(args) -> int:
    from .dataset.writer import DatasetError
    from .pipeline.merge import merge

    out = Path(args.out)
    _writable_dir(str(out.parent if out.parent != Path("") else Path(".")))
    try:
        merge(out, args.parts)
    except DatasetError as e:
        raise UsageError(str(e)) from None
    except OSError as e:  # a full disk, a vanished file: the merge left no OUT behind
        raise UsageError(f"merge: cannot write {str(out)!r}: {e.strerror or e}; nothing was merged") from None
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"generate": cmd_generate, "scenes": cmd_scenes, "config": cmd_config, "bench": cmd_bench,
                "view": cmd_view, "merge": cmd_merge, "info": cmd_info}
    try:
        import rapid_kernels  # noqa: F401  (quiet Warp before first use)

        return handlers[args.command](args)
    except (ConfigError, UsageError) as e:
        print(f"rapid-app: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("rapid-app: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
