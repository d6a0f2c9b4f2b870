"""Why refined classes fail, per scene family: the global-plan bench's 9 queries a family
(two scenes, rng [7, i]) through plan_classes, counting each class's result reason.
Usage: python .ci/plan_reasons.py [FAMILY,FAMILY,...]   (CPU; default office,maze,warehouse)."""
import collections
import re
import sys

import numpy as np

from rapid_app.config import Config
from rapid_app.pipeline.loop import privileged_map
from rapid_app.planning.esdf_map import EsdfMap
from rapid_app.planning.topo import plan_classes
from rapid_app.scenes import generate_scene
from rapid_app.scenes.startgoal import sample_start_goal

cfg = Config()
for fam in (sys.argv[1].split(",") if len(sys.argv) > 1 else ["office", "maze", "warehouse"]):
    maps = []
    for seed in (1, 2):
        sc = generate_scene(fam, seed, cfg.scenes)
        maps.append((sc, EsdfMap.from_global_map(privileged_map(sc, cfg, "cpu"))))
    cnt = collections.Counter()
    for i in range(9):
        sc, em = maps[i % 2]
        rng = np.random.default_rng([7, i])
        s, g = sample_start_goal(sc, rng, cfg.scenes)
        res, classes = plan_classes(em, s, g, cfg.planner, rng=rng, family=fam, device="cpu")
        for c in classes:
            cnt[re.sub(r" at t = [0-9.]+ s", "", c.reason)] += 1
    print(fam, dict(cnt), flush=True)
