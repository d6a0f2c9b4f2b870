"""Schema-conformant episodes for the storage tests (the writer's input format):
``rapid_app.dataset.synthetic.make_episode`` and a small schema.

The storage layer is tested on its own here; the end-to-end test of ``rapid-app
generate`` feeds it real episodes."""

from rapid_app.dataset import Schema
from rapid_app.dataset.synthetic import make_episode

SMALL = Schema(K=2, M=8, N=20, depth_size=16, bev_size=10, with_bev=True)

__all__ = ["SMALL", "make_episode"]
