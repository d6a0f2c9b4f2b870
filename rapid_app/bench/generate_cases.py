"""End-to-end benchmark of the data-collection loop (issue 7): ``rapid-app bench generate``.

M forest maps are planned once; each map's episode is replicated to N / M drones (each
its own episode seed: dynamics, wind, noise), and the N drones fly as one multi-map fleet ``STEPS`` logging steps (1 s
of flight at 20 Hz) per run through the whole loop: rendering and depth, local maps,
temporal state, local replanning, actions, records, physics. Throughput is simulated
drone-seconds per wall-second; ``details`` gives logged steps/s and the time split by
stage (device-synchronised at each stage boundary).

Sizes MODE:WxH:N[:M]: MODE analytic or sgm (stereo + SGM), the camera resolution, N drones,
M maps (default 1; N a multiple of M).
"""

from __future__ import annotations

import dataclasses

from . import Benchmark, Case, register

STEPS = 20


def _generate_case(size: str, device: str) -> Case:
    from . import bench_config
    from ..pipeline.loop import fly, plan_map
    from ..pipeline.run import schema_for
    from ..pipeline.workplan import make_workplan

    mode, img, n, *rest = size.split(":")
    w, h = (int(v) for v in img.split("x"))
    n, maps = int(n), int(rest[0]) if rest else 1
    if maps < 1 or n % maps:
        raise ValueError(f"bench generate: size {size!r}: N = {n} drones must be a multiple of M = {maps} maps")
    cfg = bench_config([f"sensor.depth_mode={mode}", f"sensor.width={w}", f"sensor.height={h}",
                        f"scenes.num_maps={maps}", "planner.global_trajectories_per_map=[1, 1]",
                        "planner.topo_paths=[1, 1]", "scenes.start_goal_distance=[40.0, 60.0]",
                        "generate.families=[forest]"])
    plans = []
    for job in make_workplan(cfg, families=["forest"]):
        plan = plan_map(job, cfg, device=device, log=lambda m: None)
        if not plan.episodes:
            raise RuntimeError(f"bench generate: the forest map {job.scene_seed} has no feasible plan")
        base = plan.episodes[0]
        plan.episodes = [dataclasses.replace(base, episode_id=f"{base.episode_id}-{i}", seed=base.seed + i)
                         for i in range(n // maps)]
        plans.append(plan)
    schema = schema_for(cfg)
    timers: dict = {}
    runs = {"n": 0}

    def run():
        runs["n"] += 1
        return fly(plans, cfg, schema, device=device, max_steps=STEPS, timers=timers)

    def details():
        total = sum(timers.values()) or 1.0
        out = {"logged steps/s": n * STEPS * runs["n"] / total}
        out.update({f"{k} %": 100.0 * v / total for k, v in timers.items()})
        return out

    seconds = STEPS / cfg.data.logging_hz
    return Case(size=size, work=f"{n} drones x {seconds:g} s of flight ({STEPS} logged steps), {maps} forest map(s), {mode} "
                                f"{w}x{h} -> 64x64", run=run, items=int(n * seconds), unit="drone-s",
                details=details)


register(Benchmark(
    name="generate",
    description="the whole data-collection loop (Algorithm 5): simulated drone-seconds per wall-second, by stage",
    sizes=["analytic:160x120:4", "analytic:160x120:4:2", "sgm:640x480:4", "sgm:640x480:64", "sgm:640x480:256:4",
           "sgm:640x480:1024:4", "sgm:640x480:1024:32"],
    quick_sizes=["analytic:160x120:4"],
    heavy=["sgm:640x480:64", "sgm:640x480:256:4", "sgm:640x480:1024:4", "sgm:640x480:1024:32"],
    peer_name=None,
    prepare=_generate_case,
))
