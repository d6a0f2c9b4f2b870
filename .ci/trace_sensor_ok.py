"""Diagnostic (not a test): rapid-app generate with a trace of every capture in $TRACE (default /tmp/trace_sensor_ok.jsonl): the map (by illuminance), frame, drone, kept share (sensor_ok), speed, camera height and the optical axis z. Run: python .ci/trace_sensor_ok.py generate --out DIR"""
import json, os, sys, numpy as np
from rapid_app.sensors import depth_camera as dc
from rapid_app import cli
LOG = open(os.environ.get("TRACE", "/tmp/trace_sensor_ok.jsonl"), "w")
_begin, _finish = dc.DepthCamera.begin_capture, dc.DepthCamera.finish_capture
def begin(self, cam_pos, cam_quat, **kw):
    st = _begin(self, cam_pos, cam_quat, **kw)
    st["_pos"] = np.asarray(cam_pos).copy()
    st["_q"] = np.asarray(cam_quat).copy()
    st["_speed"] = kw.get("speed")
    return st
def finish(self, st, disp=None, host=True):
    # (a diagnostic: reading the frame and its shares here waits for a pipelined capture)
    res = _finish(self, st, disp, host=host)
    out = res if host else res.numpy()
    sp = st["_speed"]
    for i in range(len(out)):
        # optical z axis in world: rotate (0,0,1)
        x, y, z, w = st["_q"][i]
        fz = np.array([2*(x*z + w*y), 2*(y*z - w*x), 1 - 2*(x*x + y*y)])
        LOG.write(json.dumps({"fam": getattr(self, "_fam", "?"), "ill": self.illuminance, "frame": st["frame"], "i": i,
                              "kept": float(self.last_kept[i]), "truth": float(self.last_truth_valid[i]),
                              "speed": float(sp[i]) if sp is not None else None, "z": float(st["_pos"][i][2]),
                              "fz_z": float(fz[2]), "ret": float((out[i] > 0).mean())}) + "\n")
    return res
dc.DepthCamera.begin_capture, dc.DepthCamera.finish_capture = begin, finish
if __name__ == "__main__":
    sys.exit(cli.main(sys.argv[1:]))
