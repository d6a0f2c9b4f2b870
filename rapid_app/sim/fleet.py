"""A fleet of N quadrotors in Newton with the geometric controller in the loop (spec 3.6,
7.4, 10.3). One Newton world per drone: drones never interact, and every drone may fly in
its own scene (the collision test reads each drone's scene set or map).

Frames and units: world ENU (z up), body FLU; m, s, rad, N. Newton's ``body_q`` is
(p, quat x y z w) of the body (COM at the body origin), ``body_qd`` the world-frame
(v, w) of the COM, ``body_f`` the world-frame (force, torque) about the COM.

One control period (1 / controller_hz, default 20 ms) is one sequence of launches, the
unit that :meth:`QuadrotorFleet.capture` records into a graph:

    odometry (truth + VIO estimate) -> controller (eqs. 79-83) -> tick += 1
    repeat physics_hz / controller_hz times (default 10, i.e. 500 Hz):
        wind (eq. 51 + Dryden) -> actuators (clip, rate loop, motor lag) -> body_f
        -> Newton SolverSemiImplicit step -> collision test (distance < 0.3 m) -> step += 1

Nothing in it allocates, copies to the host or branches on device data, so it is
capturable with ``wp.ScopedCapture`` on CUDA (and on the CPU). Newton's semi-implicit
integrator is symplectic Euler: v += a dt, x += v dt, quaternion integrated to first order
and normalised; its angular damping is set to zero (no fake drag).

Newton contacts are not used: the terminal test ends an episode at 0.3 m true clearance,
before any part of a 0.17 m-arm drone can touch the scene, so contact forces would only
act after the episode is over, and the drones carry no collision shapes (none of the
per-step collision pipeline runs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from rapid_kernels.actuator import Actuators
from rapid_kernels.collision import CollisionMonitor, advance
from rapid_kernels.control import GRAVITY, GeometricController
from rapid_kernels.odometry import Odometry
from rapid_kernels.wind import Wind

from .episode import EpisodeParams, nominal_episode


@dataclass
class FleetLog:
    """Host copies at control ticks: t (T,) s; pos, vel (T, N, 3) truth; est_pos (T, N, 3)
    VIO; rot (T, N, 4) xyzw; thrust_cmd (T, N) N; rate_cmd (T, N, 3) rad/s (before clip);
    thrust_act (T, N) N; omega (T, N, 3) body rad/s; pos_err (T, N, 3) m (reference - truth
    at the tick, as the controller saw it when feedback is truth)."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    est_pos: np.ndarray
    rot: np.ndarray
    thrust_cmd: np.ndarray
    rate_cmd: np.ndarray
    thrust_act: np.ndarray
    omega: np.ndarray
    pos_err: np.ndarray


class QuadrotorFleet:
    """N quadrotors, each a 6-DOF Newton rigid body in its own world.

    Parameters (keyword-only besides n): ``cfg`` a :class:`rapid_app.config.Config`
    (sim, data and randomization sections; default the spec's values); ``device``;
    ``collision`` a :class:`rapid_kernels.collision.CollisionMonitor` (exact or ESDF mode;
    None: no test), tested after every physics step in :meth:`step` (plain or captured) and
    :meth:`advance_physics`;
    ``seed`` keys the wind turbulence and VIO noise streams.
    """

    def __init__(self, n: int, *, cfg=None, device: str = "cpu", collision: CollisionMonitor | None = None,
                 seed: int = 0):
        from ..config import Config
        from . import import_newton

        newton = import_newton()

        self.cfg = cfg = cfg or Config()
        s = cfg.sim
        self.n = int(n)
        self.device = device
        ratio = cfg.data.physics_hz / cfg.data.controller_hz
        self.substeps = int(round(ratio))
        if self.substeps < 1 or abs(ratio - self.substeps) > 1e-6:
            raise ValueError(f"data.physics_hz / data.controller_hz = {ratio}: must be a whole number >= 1")
        self.dt = 1.0 / cfg.data.physics_hz
        self.dt_ctrl = self.substeps * self.dt
        self.feedback = s.controller_feedback

        drone = newton.ModelBuilder(gravity=(0.0, 0.0, -GRAVITY))
        # A body without joints is a free 6-DOF body in Newton's maximal coordinates; no
        # shape, so the mass and inertia are exactly what we set (lock_inertia).
        drone.add_link(mass=float(cfg.data.drone_mass_kg), inertia=wp.mat33(*np.diag(s.inertia).ravel()),
                       lock_inertia=True, label="quadrotor")
        builder = newton.ModelBuilder(gravity=(0.0, 0.0, -GRAVITY))
        builder.replicate(drone, copy_count=self.n)
        self.model = builder.finalize(device=device)
        self.solver = newton.solvers.SolverSemiImplicit(self.model, angular_damping=0.0)
        self.state_0 = self.model.state()
        self.state_1 = self.model.state()
        # A Control made once: SolverSemiImplicit.step would otherwise allocate one per call.
        self.control = self.model.control()

        self.controller = GeometricController(self.n, device=device)
        self.actuators = Actuators(self.n, f_min=s.thrust_range[0], f_max=s.thrust_range[1], rate_max=s.rate_limit,
                                   rate_gain=s.rate_loop_gain, torque_max=s.torque_limit, device=device)
        self.wind = Wind(self.n, rho=s.air_density, cd=s.drag_cd, area=s.drag_area, seed=seed, device=device)
        self.odometry = Odometry(self.n, sigma_p=s.vio_sigma_pos, sigma_v=s.vio_sigma_vel, sigma_att=s.vio_sigma_att,
                                 sigma_b=s.vio_drift_walk, seed=seed + 1, device=device)
        self.collision = collision
        if collision is not None:
            # The exact monitor evaluates the moving obstacles at (step + 1) dt + t0.
            collision.bind_clock(self.dt)
        self.step_counter = wp.zeros(1, dtype=wp.int32, device=device)
        self.graph = None
        self.open_loop = False
        self.params: EpisodeParams | None = None
        self.reset(nominal_episode(self.n, mass=cfg.data.drone_mass_kg, inertia=s.inertia, tau=s.motor_tau, kp=s.kp,
                                   kv=s.kv, kr=s.kr))

    # ---- episode ---------------------------------------------------------------------
    def reset(self, params: EpisodeParams, *, pos=None, yaw=None, vel=None, thrust=None):
        """Start an episode for every drone (host -> device copies; call outside capture).

        params: the dynamics (see :mod:`rapid_app.sim.episode`); pos (N, 3) m, yaw (N,) rad,
        vel (N, 3) m/s: the initial state (default origin, 0, rest). The motors start at
        ``thrust`` (N,) N, default the hover thrust m g, and zero torque. The reference
        becomes "hold the start pose" until :meth:`set_reference`."""
        if params.n != self.n:
            raise ValueError(f"QuadrotorFleet.reset: params for {params.n} drones, fleet has {self.n}")
        self.params = params
        n = self.n
        pos = np.zeros((n, 3)) if pos is None else np.asarray(pos, np.float64).reshape(n, 3)
        yaw = np.zeros(n) if yaw is None else np.asarray(yaw, np.float64).reshape(n)
        vel = np.zeros((n, 3)) if vel is None else np.asarray(vel, np.float64).reshape(n, 3)
        q = np.zeros((n, 7), np.float32)
        q[:, :3] = pos
        q[:, 5] = np.sin(0.5 * yaw)
        q[:, 6] = np.cos(0.5 * yaw)
        qd = np.zeros((n, 6), np.float32)
        qd[:, :3] = vel
        for st in (self.state_0, self.state_1):
            st.body_q.assign(q)
            st.body_qd.assign(qd)
            st.body_f.zero_()
        m = self.model
        inertia = np.zeros((n, 3, 3), np.float32)
        inertia[:, [0, 1, 2], [0, 1, 2]] = params.inertia
        m.body_mass.assign(params.mass.astype(np.float32))
        m.body_inv_mass.assign((1.0 / params.mass).astype(np.float32))
        m.body_inertia.assign(inertia)
        inv = np.zeros_like(inertia)
        inv[:, [0, 1, 2], [0, 1, 2]] = 1.0 / params.inertia
        m.body_inv_inertia.assign(inv)
        self.actuators.tau.assign(params.tau.astype(np.float32))
        hover = params.mass * GRAVITY if thrust is None else np.broadcast_to(np.asarray(thrust, np.float64), (n,))
        self.actuators.thrust_act.assign(hover.astype(np.float32))
        self.actuators.torque_act.zero_()
        # The controller is told the drone's own mass (a calibrated hover thrust).
        self.controller.set_gains(params.kp, params.kv, params.kr, params.mass)
        self.controller.thrust.assign(hover.astype(np.float32))
        self.controller.rate.zero_()
        self.controller.tick.zero_()
        self.wind.set_episode(params.wind_mean, turbulence=self.cfg.sim.turbulence)
        self.odometry.set_episode(params.drift_vel)
        self.step_counter.zero_()
        self.phys_steps = 0  # host copy of step_counter for advance_physics
        if self.collision is not None:
            self.collision.reset()
        z = np.zeros((n, 1, 3))
        self.set_reference(pos[:, None, :], z, z, yaw[:, None])

    def set_reference(self, p, v, a, yaw, *, jerk=None, yaw_rate=None, offset=None):
        """Reference at control ticks: p, v, a, jerk (N, K, 3); yaw, yaw_rate (N, K). Row k
        is for tick offset + k (offset (N,), default 0: row k is t = k / controller_hz
        after the reset). A different K re-allocates and drops a captured graph."""
        old = self.controller.ref_len
        self.controller.set_reference(p, v, a, yaw, jerk=jerk, yaw_rate=yaw_rate, offset=offset)
        if self.controller.ref_len != old:
            self.graph = None

    def set_command(self, thrust, rate):
        """Open loop: hold collective thrust (N,) N and body-rate commands (N, 3) rad/s
        (before saturation and clipping) instead of running the controller; ``None``
        returns to closed loop. Drops a captured graph (it recorded the other mode)."""
        self.graph = None
        if thrust is None:
            self.open_loop = False
            return
        self.open_loop = True
        self.controller.thrust.assign(np.broadcast_to(np.asarray(thrust, np.float32), (self.n,)).copy())
        self.controller.rate.assign(np.broadcast_to(np.asarray(rate, np.float32), (self.n, 3)).copy())

    # ---- stepping --------------------------------------------------------------------
    def _control_tick(self, s0):
        """Odometry and the controller at a control tick, from the state in ``s0``."""
        od = self.odometry
        od.update(s0.body_q, s0.body_qd, self.dt_ctrl, self.controller.tick)
        if self.open_loop:
            pass  # commands stay what set_command wrote
        elif self.feedback == "vio":
            self.controller.update(od.est_pos, od.est_vel, od.est_rot)
        else:
            self.controller.update(od.pos, od.vel, od.rot)
        advance(self.controller.tick, self.device)

    def _physics_step(self, s0, s1):
        """One physics step s0 -> s1: wind, actuators, Newton, collision test."""
        self.wind.step(s0.body_q, s0.body_qd, self.dt, self.step_counter)
        self.actuators.step(self.model.body_inertia, s0.body_q, s0.body_qd, self.controller.thrust,
                            self.controller.rate, self.wind.force, s0.body_f, self.dt)
        self.solver.step(s0, s1, self.control, None, self.dt)
        if self.collision is not None:
            self.collision.update(s1.body_q, self.step_counter)
        advance(self.step_counter, self.device)

    def _control_period(self):
        s0, s1 = self.state_0, self.state_1
        self._control_tick(s0)
        for _ in range(self.substeps):
            self._physics_step(s0, s1)
            s0, s1 = s1, s0
        if self.substeps % 2:
            # Odd substep count: bring the newest state back into state_0 so every period
            # (and a graph replay) starts from the same buffers.
            wp.copy(self.state_0.body_q, s0.body_q)
            wp.copy(self.state_0.body_qd, s0.body_qd)

    def advance_physics(self, n: int, imu=None):
        """Advance ``n`` physics steps, running the controller whenever a control tick is
        due (every ``substeps`` physics steps since the reset). Sensing and logging can then
        happen at times that are not control ticks (20 Hz logging against the 50 Hz
        controller: a log step is 25 physics steps, 2.5 control periods). Plain launches;
        the end state is always in ``state_0``. ``imu`` (rapid_app.sim.imu_log.ImuLog) sees
        every step's states before and after."""
        s0, s1 = self.state_0, self.state_1
        for _ in range(int(n)):
            if self.phys_steps % self.substeps == 0:
                self._control_tick(s0)
            self._physics_step(s0, s1)
            if imu is not None:
                imu.physics_step(s0, s1, self.phys_steps)
            wp.copy(s0.body_q, s1.body_q)
            wp.copy(s0.body_qd, s1.body_qd)
            self.phys_steps += 1

    def capture(self):
        """Record one control period into a graph (CUDA graph on GPUs; Warp's CPU capture
        elsewhere); :meth:`step` replays it. One period runs first so that module loading
        and first-call work are not captured; the fleet's state is restored afterwards, so
        capturing does not advance the episode."""
        saved = [(a, wp.clone(a)) for a in self._mutable_arrays()]
        self._control_period()
        for a, b in saved:
            wp.copy(a, b)
        with wp.ScopedCapture(device=self.device) as cap:
            self._control_period()
        self.graph = cap.graph
        return self.graph

    def _mutable_arrays(self):
        out = [self.state_0.body_q, self.state_0.body_qd, self.state_0.body_f, self.state_1.body_q,
               self.state_1.body_qd, self.state_1.body_f, self.step_counter]
        c, a, w, o = self.controller, self.actuators, self.wind, self.odometry
        out += [c.thrust, c.rate, c.pos_err, c.tick, a.thrust_act, a.torque_act, a.rate_clipped, w.turb, w.force,
                w.velocity, o.pos, o.vel, o.rot, o.omega, o.est_pos, o.est_vel, o.est_rot, o.drift, o.drift_vel]
        if self.collision is not None:
            out += [self.collision.dist, self.collision.min_dist, self.collision.hit_step]
        return out

    def step(self, periods: int = 1):
        """Advance ``periods`` control periods (each substeps physics steps)."""
        for _ in range(int(periods)):
            if self.graph is not None:
                wp.capture_launch(self.graph)
            else:
                self._control_period()
            self.phys_steps += self.substeps

    # ---- host helpers ----------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """(N, 3) m, world (a host copy)."""
        return self.state_0.body_q.numpy()[:, :3].copy()

    def collisions(self):
        """(hit_step (N,) int, -1 none; min clearance (N,) m): host copies."""
        if self.collision is None:
            raise RuntimeError("QuadrotorFleet.collisions: the fleet has no CollisionMonitor")
        return self.collision.hit_step.numpy().copy(), self.collision.min_dist.numpy().copy()

    def run(self, periods: int, *, log: bool = True) -> FleetLog | None:
        """Step ``periods`` control periods; with ``log`` copy the state at every tick
        (t = 0 is the state before the first period). Host copies sync the device: for
        tests and small studies, not for throughput."""
        if not log:
            self.step(periods)
            return None
        rec = {k: [] for k in FleetLog.__dataclass_fields__}

        def snap(k):
            q = self.state_0.body_q.numpy()
            qd = self.state_0.body_qd.numpy()
            rec["t"].append(k * self.dt_ctrl)
            rec["pos"].append(q[:, :3].copy())
            rec["rot"].append(q[:, 3:7].copy())
            rec["vel"].append(qd[:, :3].copy())
            rec["est_pos"].append(self.odometry.est_pos.numpy().copy())
            rec["thrust_cmd"].append(self.controller.thrust.numpy().copy())
            rec["rate_cmd"].append(self.controller.rate.numpy().copy())
            rec["thrust_act"].append(self.actuators.thrust_act.numpy().copy())
            rec["omega"].append(self.odometry.omega.numpy().copy())
            rec["pos_err"].append(self.controller.pos_err.numpy().copy())

        snap(0)
        for k in range(int(periods)):
            self.step(1)
            snap(k + 1)
        return FleetLog(**{k: np.asarray(v) for k, v in rec.items()})
