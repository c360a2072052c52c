"""N robots integrated together by the analytic eq (5) model (:class:`AnalyticBatch`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from delta4_env import kinematics
from delta4_env.backends.analytic.kernel import (
    _ROS2_GAMMA,
    _STATUS_TEXT,
    _WS_ROWS,
    EULER,
    FK_FAILED,
    INTEGRATORS,
    NON_FINITE,
    OK,
    _step_kernel,
    kernel_parameters,
)
from delta4_env.backends.analytic.model import (
    FK_MAX_ITER,
    FK_TOL,
    _diag,
    _joint_forces,
    _mass_from_jacobian,
    _pose_bias,
    _readonly,
    _solve,
    _task_jacobian,
    lumped_model,
)
from delta4_env.backends.base import PlantConfig
from delta4_env.errors import KinematicsError, PhysicsError
from delta4_env.friction import joint_loss_batch


def _default_friction(plant: PlantConfig) -> bool:
    """True when the plant uses PlantConfig's own friction law (the one the kernel mirrors)."""
    return type(plant).friction_torque is PlantConfig.friction_torque


def plant_friction(
    plant: PlantConfig, q: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq (5)'s tau_f (N, 4) and its slope d tau_f / d dq (N, 4) for a batch of robots.

    PlantConfig's law (:func:`delta4_env.friction.joint_loss`). A plant that overrides
    ``friction_torque`` is asked robot by robot, with slope 0.
    """
    if not _default_friction(plant):
        tau_f = np.stack([plant.friction_torque(qi, dqi) for qi, dqi in zip(q, dq, strict=True)])
        return tau_f, np.zeros_like(dq)
    rows = np.broadcast_to(plant.loss_parameters, (len(q), plant.loss_parameters.size))
    return joint_loss_batch(
        np.ascontiguousarray(q), np.ascontiguousarray(dq), np.ascontiguousarray(rows)
    )


class AnalyticBatch:
    """N independent robots integrated together by eq (5): one plant for all
    (``AnalyticBatch(plant, n)``) or one plant each (:meth:`from_plants`).

    Integrators (``integrator``), each at h = control_dt / substeps:

    - ``"euler"`` (default): semi-implicit (symplectic) Euler, dq first, then q with the new dq;
      the friction slope D is taken linearly implicit, (M + h D) q_ddot = rhs;
    - ``"ros2"``: the 2-stage, 2nd-order Rosenbrock-W method (Verwer et al. 1999) with
      W = M + (1 + 1/sqrt 2) h D: second order whatever D, L-stable in the friction. About 2x
      the cost of a batched Euler step; at 1 ms, 600-3600x more accurate without friction,
      ~6x with stiff Coulomb friction (measured over 0.5 s against a fine-step reference).

    After every (sub)step the platform pose x of each robot is found by Newton on eq (1) from
    the second-order Taylor prediction x + J_x dq_h + 1/2 (J_x_dot dq_h) (one iteration in
    practice). Torques and the external force are held over a control period.

    ``strict`` (default): a robot that diverges (singular pose, FK failure, non-finite state)
    raises :class:`PhysicsError`. Otherwise its ``status`` is set and it is frozen until reset.
    ``use_numba`` (default True) picks the compiled kernel or the numpy reference path (one
    shared plant only); a plant that overrides ``friction_torque`` always takes the numpy path,
    with its friction explicit.
    """

    def __init__(
        self,
        plant: PlantConfig | Sequence[PlantConfig],
        n: int | None = None,
        control_dt: float = 1e-3,
        substeps: int = 1,
        *,
        integrator: str = "euler",
        use_numba: bool | None = None,
        strict: bool = True,
    ) -> None:
        plants = (plant,) * _count(n) if isinstance(plant, PlantConfig) else tuple(plant)
        if not plants or not all(isinstance(p, PlantConfig) for p in plants):
            raise ValueError("plants must be a non-empty sequence of PlantConfig")
        if n is not None and _count(n) != len(plants):
            raise ValueError(f"n = {n} does not match the {len(plants)} plants given")
        if not (isinstance(control_dt, int | float) and control_dt > 0.0):
            raise ValueError(f"control_dt must be > 0 s, got {control_dt!r}")
        if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(INTEGRATORS)}, got {integrator!r}")
        self.plants = plants
        self.shared = all(p == plants[0] for p in plants)
        self.plant = plants[0]  # the plant of robot 0 (of every robot when ``shared``)
        self.n = len(plants)
        self.control_dt = float(control_dt)
        self.substeps = int(substeps)
        self.h = self.control_dt / self.substeps
        self.integrator = integrator
        self._method = INTEGRATORS[integrator]
        self.strict = strict
        numba_ok = all(_default_friction(p) for p in plants)
        if use_numba is False or not numba_ok:
            if not self.shared:
                raise ValueError("the numpy path needs one plant shared by every robot")
            self.use_numba = False
        else:
            self.use_numba = True
        self._desc = self.plant.description
        self._lm = lumped_model(self._desc)
        rows: dict[int, np.ndarray] = {}
        for p in plants:
            if id(p) not in rows:
                rows[id(p)] = kernel_parameters(p)
        self._prm = np.stack([rows[id(p)] for p in plants])
        self._q = np.zeros((self.n, 4))
        self._dq = np.zeros((self.n, 4))
        self._x = np.zeros((self.n, 4))
        self._trig = np.zeros((self.n, 2, 4))  # cos q, sin q: the kernel's cache
        self._tau = np.zeros((self.n, 4))
        self._fext = np.zeros((self.n, 3))
        self._status = np.full(self.n, NON_FINITE, dtype=np.int8)  # not reset yet
        self._ws = np.zeros((_WS_ROWS, 4))
        self._piv = np.zeros(4, dtype=np.int64)
        self.steps = 0
        homes = [p.description.home_pose for p in plants]
        q0 = np.stack(
            [kinematics.inverse(p.description, h) for p, h in zip(plants, homes, strict=True)]
        )
        self.reset(q0, None, np.stack(homes))

    @classmethod
    def from_plants(
        cls,
        plants: Sequence[PlantConfig],
        control_dt: float = 1e-3,
        substeps: int = 1,
        *,
        integrator: str = "euler",
        strict: bool = True,
    ) -> AnalyticBatch:
        """One robot per plant, each with its own masses, payload, friction and ripple (the
        compiled kernel reads one parameter row per robot)."""
        return cls(plants, None, control_dt, substeps, integrator=integrator, strict=strict)

    def set_row(self, i: int, plant: PlantConfig) -> None:
        """Make ``plant`` robot ``i``'s truth in the compiled kernel only (an episode's draws,
        e.g. its ripple phases, on a plant of the same description as before): O(1), for a
        batch that resets its robots one by one. :attr:`plants` is not updated."""
        if plant.description is not self.plants[i].description and plant.description != (
            self.plants[i].description
        ):
            raise ValueError("set_row: the plant's description differs: use set_plant")
        self._prm[i] = kernel_parameters(plant)

    def set_plant(self, i: int, plant: PlantConfig) -> None:
        """Make ``plant`` robot ``i``'s truth (its state is kept: reset it next)."""
        if not isinstance(plant, PlantConfig):
            raise TypeError(f"plant must be a PlantConfig, got {type(plant).__name__}")
        if not self.use_numba and plant != self.plant:
            raise ValueError("the numpy path needs one plant shared by every robot")
        plants = list(self.plants)
        plants[i] = plant
        self.plants = tuple(plants)
        self.shared = all(p == plants[0] for p in plants)
        self.plant = plants[0]
        self._desc = self.plant.description
        self._lm = lumped_model(self._desc)
        self._prm[i] = kernel_parameters(plant)

    # -- state ----------------------------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        """Joint angles (N, 4), rad (a read-only view)."""
        return _readonly(self._q)

    @property
    def dq(self) -> np.ndarray:
        """Joint velocities (N, 4), rad/s (a read-only view)."""
        return _readonly(self._dq)

    @property
    def x(self) -> np.ndarray:
        """Platform poses (N, 4) = (X, Y, Z, theta) (a read-only view)."""
        return _readonly(self._x)

    @property
    def status(self) -> np.ndarray:
        """Per-robot status (N,): OK, FK_FAILED, SINGULAR or NON_FINITE (a read-only view)."""
        return _readonly(self._status)

    @property
    def t(self) -> float:
        """Time since the last full reset, s."""
        return self.steps * self.control_dt

    def reset(
        self,
        q: np.ndarray,
        dq: np.ndarray | float | None = None,
        pose: np.ndarray | None = None,
        indices: np.ndarray | None = None,
    ) -> None:
        """Set (q, dq) of all robots, or of ``indices`` only. ``pose`` is a guess (default: the
        home pose) refined by FK on the plant's own geometry, so the loops close exactly even
        when the plant's description differs from the caller's. A full reset zeroes the time."""
        idx = np.arange(self.n) if indices is None else np.asarray(indices, dtype=np.int64)
        shape = (len(idx), 4)
        q = np.broadcast_to(np.asarray(q, dtype=float), shape)
        dq = np.broadcast_to(np.asarray(0.0 if dq is None else dq, dtype=float), shape)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            raise ValueError("reset: q and dq must be finite")
        if pose is None:
            guess = np.stack([self.plants[i].description.home_pose for i in idx])
        else:
            guess = np.broadcast_to(np.asarray(pose, dtype=float), shape)
        x = np.empty(shape)
        groups: dict[int, list[int]] = {}
        for row, i in enumerate(idx):  # FK on each robot's own geometry, one call per plant
            groups.setdefault(id(self.plants[i].description), []).append(row)
        for rows in groups.values():
            desc = self.plants[idx[rows[0]]].description
            try:
                x[rows], _ = kinematics.forward(desc, q[rows], guess[rows], tol=FK_TOL, max_iter=50)
            except KinematicsError as exc:
                raise ValueError(f"reset: no platform pose closes the loops at q: {exc}") from None
        self._q[idx], self._dq[idx], self._x[idx] = q, dq, x
        self._trig[idx, 0], self._trig[idx, 1] = np.cos(q), np.sin(q)
        self._status[idx] = OK
        if indices is None:
            self.steps = 0

    # -- stepping -----------------------------------------------------------------------------
    def step(self, tau: np.ndarray, f_ext: np.ndarray | None = None) -> None:
        """Apply joint torques ``tau`` (N, 4) N m and an optional force ``f_ext`` (N, 3) N on
        each platform centre, for one control period."""
        self._tau[...] = tau
        if f_ext is None:
            self._fext.fill(0.0)
        else:
            self._fext[...] = f_ext
        if self.use_numba:
            failed = _step_kernel(
                self._prm,
                self._q,
                self._dq,
                self._x,
                self._trig,
                self._tau,
                self._fext,
                self.h,
                self.substeps,
                self._method,
                self._status,
                self._ws,
                self._piv,
            )
        else:
            failed = self._numpy_step()
        self.steps += 1
        if failed and self.strict:
            self._raise()

    def _raise(self) -> None:
        bad = np.flatnonzero(self._status != OK)
        i = int(bad[0])
        raise PhysicsError(
            f"analytic backend: robot {i} of {self.n}: {_STATUS_TEXT[int(self._status[i])]} "
            f"at t = {self.t:.4g} s (q = {np.degrees(self._q[i]).round(2).tolist()} deg); "
            f"{len(bad)} robot(s) failed"
        )

    # -- the pure-numpy path (the same integrators, built on delta4_env.kinematics) ----------
    def _np_dynamics(self, q, dq, x, tau, fext):
        """J_x, rhs = tau - tau_f - bias + J_x^T (F, 0), M and the friction slope D."""
        desc, plant = self._desc, self.plant
        jx = _task_jacobian(desc, q, x)
        bias = _joint_forces(desc, q, dq, np.zeros_like(dq), jx, _pose_bias(desc, x, q, dq, jx))
        bias -= np.einsum("nki,nk->ni", jx[:, :3, :], fext)
        m = _mass_from_jacobian(desc, q, jx)
        tau_f, slope = plant_friction(plant, q, dq)
        return jx, tau - bias - tau_f, m, slope

    def _np_advance(self, q, x, jx, dqh):
        """x(q + dqh): Taylor predictor, then Newton on eq (1) per robot; (x, converged)."""
        desc = self._desc
        x = x + np.einsum("nij,nj->ni", jx, dqh) + 0.5 * _pose_bias(desc, x, q, dqh, jx)
        q = q + dqh
        for it in range(FK_MAX_ITER + 1):
            phi = kinematics.closure_residual(desc, x, q)
            done = np.all(np.abs(phi) <= FK_TOL, axis=-1)  # NaN: not done
            if it == FK_MAX_ITER or np.all(done):
                break
            todo = ~done
            jxc, _ = kinematics.constraint_jacobians(desc, x[todo], q[todo])
            x[todo] -= _solve(jxc, phi[todo])
        return x, done

    def _np_substep(self, q, dq, x, tau, fext):
        """One (sub)step of the active robots; returns (q, dq, x, status)."""
        h = self.h
        if self._method == EULER:
            jx, rhs, m, slope = self._np_dynamics(q, dq, x, tau, fext)
            dq = dq + h * _solve(m + h * _diag(slope), rhs)
            x, fk_ok = self._np_advance(q, x, jx, h * dq)
            q = q + h * dq
        else:
            gh = _ROS2_GAMMA * h
            jx, rhs, m, slope = self._np_dynamics(q, dq, x, tau, fext)
            w = m + gh * _diag(slope)
            k1 = _solve(w, rhs)
            qs, dqs = q + h * dq, dq + h * k1
            xs, fk_ok = self._np_advance(q, x, jx, h * dq)
            jxs, rhss, ms, _ = self._np_dynamics(qs, dqs, xs, tau, fext)
            r2 = np.einsum("nij,nj->ni", m, _solve(ms, rhss)) - 2.0 * (rhs - gh * slope * k1)
            dq = dq + h * (1.5 * k1 + 0.5 * _solve(w, r2))
            x, fk_ok2 = self._np_advance(qs, xs, jxs, 0.5 * h * h * k1)
            q = qs + 0.5 * h * h * k1
            fk_ok &= fk_ok2
        finite = np.all(np.isfinite(q), axis=-1) & np.all(np.isfinite(dq), axis=-1)
        status = np.where(finite, np.where(fk_ok, OK, FK_FAILED), NON_FINITE).astype(np.int8)
        return q, dq, x, status

    def _numpy_step(self) -> int:
        idx = np.flatnonzero(self._status == OK)
        with np.errstate(all="ignore"):
            for _ in range(self.substeps):
                if idx.size == 0:
                    break
                q, dq, x, st = self._np_substep(
                    self._q[idx], self._dq[idx], self._x[idx], self._tau[idx], self._fext[idx]
                )
                self._q[idx], self._dq[idx], self._x[idx], self._status[idx] = q, dq, x, st
                idx = idx[st == OK]
            self._trig[:, 0], self._trig[:, 1] = np.cos(self._q), np.sin(self._q)
        return int(np.sum(self._status != OK))


def _count(n: object) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    return int(n)
