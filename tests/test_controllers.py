"""PID (eq 12), SPID (eq 13), SMC (eqs 14-20), SSMC (eqs 25-31): laws, units, interface.

Expected numbers are written out by hand (errors in degrees, u in volts, e = q_d - q).
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

import baselines
from baselines import registry
from baselines.controller import u_to_action
from baselines.gains import GainsError, PIDGains, parse_table, table1
from delta4_env import observation as obs_layout
from delta4_env.description import load

DT = 1e-3
# e = q_d - q = [0.5, -1, 0.25, 0] deg; e_dot = [1, 0, 4, -3] deg/s; q_ddot_d in deg/s^2
Q = np.radians([10.0, 20.0, 30.0, 40.0])
Q_REF = np.radians([10.5, 19.0, 30.25, 40.0])
DQ = np.radians([1.0, -2.0, 0.0, 3.0])
DQ_REF = np.radians([2.0, -2.0, 4.0, 0.0])
DDQ_REF = np.radians([100.0, 0.0, -50.0, 20.0])
INPUTS = (Q, DQ, Q_REF, DQ_REF, DDQ_REF)
I0 = [0.1, -0.2, 0.0, 0.3]  # int e dt (deg*s), given PID state
J0 = [0.01, 0.0, -0.02, 0.0]  # int delta e dt (deg*s), given cross-coupling state

# Cross-coupled signals for these inputs with beta = 2 (eqs 10-11), by hand:
# delta e = [2*0.5 - 0 + 1, -2 - 0.5 - 0.25, 0.5 + 1 - 0, 0 - 0.25 - 0.5]
DELTA_E = [2.0, -2.75, 1.5, -0.75]
# delta e_dot = [2*1 + 3 - 0, 0 - 1 - 4, 8 - 0 + 3, -6 - 4 - 1]
DELTA_DE = [5.0, -5.0, 11.0, -11.0]
E_STAR = [
    0.5 + 2 * (0.01 + 2.0 * DT),
    -1.0 + 2 * (0.0 - 2.75 * DT),
    0.25 + 2 * (-0.02 + 1.5 * DT),
    0.0 + 2 * (0.0 - 0.75 * DT),
]
DE_STAR = [1.0 + 2 * 2.0, 0.0 + 2 * -2.75, 4.0 + 2 * 1.5, -3.0 + 2 * -0.75]


def ring_laplacian(x: np.ndarray) -> np.ndarray:
    """(delta x)_i = 2 x_i - x_{i-1} - x_{i+1}, written independently of baselines.coupling."""
    return 2 * x - np.roll(x, 1, axis=-1) - np.roll(x, -1, axis=-1)


def obs_from(q, dq, q_ref, dq_ref, ddq_ref) -> np.ndarray:
    obs = np.zeros(obs_layout.SIZE, dtype=np.float32)
    e = np.asarray(q_ref) - np.asarray(q)
    for sl, v in (
        (obs_layout.Q, q),
        (obs_layout.DQ, dq),
        (obs_layout.Q_REF, q_ref),
        (obs_layout.DQ_REF, dq_ref),
        (obs_layout.DDQ_REF, ddq_ref),
        (obs_layout.E, e),
        (obs_layout.EPS, e - np.roll(e, -1)),
    ):
        obs[sl] = v
    return obs


# ---- gains ------------------------------------------------------------------------------------
def test_table1_is_shipped_with_the_papers_numbers():
    pid, spid, smc, ssmc = (table1(n) for n in ("pid", "spid", "smc", "ssmc"))
    assert pid.kp == (40.0, 40.0, 36.5, 36.5)
    assert pid.ki == (0.5, 0.5, 0.001, 0.001)
    assert pid.kd == (0.2, 0.2, 0.25, 0.25)
    assert (spid.kp, spid.ki, spid.kd, spid.beta) == (pid.kp, pid.ki, pid.kd, (2.0,) * 4)
    assert smc.lam == (270.0, 270.0, 250.0, 240.0)
    assert smc.k == (0.2, 0.18, 0.15, 0.2)
    assert smc.eta == (0.025,) * 4
    assert (ssmc.lam, ssmc.k, ssmc.eta, ssmc.beta) == (smc.lam, smc.k, smc.eta, (2.0,) * 4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        pid.kp = (1.0,) * 4  # type: ignore[misc]


def test_gain_overrides_broadcast_and_validation():
    assert baselines.PID(kp=50).gains.kp == (50.0,) * 4
    assert baselines.SSMC(eta=[1, 2, 3, 4]).gains.eta == (1.0, 2.0, 3.0, 4.0)
    assert baselines.SPID(beta=0).gains.beta == (0.0,) * 4  # beta = 0 allowed: no coupling
    with pytest.raises(GainsError, match="gain k must be > 0"):
        baselines.SMC(k=[0.2, -0.1, 0.2, 0.2])
    with pytest.raises(ValueError, match="gain ki must be > 0"):
        baselines.PID(ki=0)
    with pytest.raises(ValueError, match="gain beta must be >= 0"):
        baselines.SSMC(beta=-1)
    with pytest.raises(ValueError, match="gain kp must be a number or 4 numbers"):
        baselines.PID(kp=[1, 2, 3])
    with pytest.raises(ValueError, match="gain kd must be finite"):
        baselines.PID(kd=float("inf"))
    with pytest.raises(ValueError, match="gain lam must be a number"):
        baselines.SMC(lam=True)
    with pytest.raises(TypeError, match="foo"):
        baselines.PID(foo=1)
    with pytest.raises(TypeError, match="beta"):
        baselines.PID(beta=2)  # PID has no beta
    with pytest.raises(TypeError, match="gains must be PIDGains"):
        baselines.PID(gains=table1("smc"))  # type: ignore[arg-type]


def test_gains_table_parser_names_the_problem():
    good = {
        "pid": {"kp": 1, "ki": 1, "kd": 1},
        "spid": {"kp": 1, "ki": 1, "kd": 1, "beta": 1},
        "smc": {"lam": 1, "k": 1, "eta": 1},
        "ssmc": {"lam": 1, "k": 1, "eta": 1, "beta": 0},
    }
    parsed = parse_table(good, "t.toml")
    assert parsed["ssmc"].beta == (0.0,) * 4
    with pytest.raises(GainsError, match=r"missing table \[smc\]"):
        parse_table({k: v for k, v in good.items() if k != "smc"}, "t.toml")
    with pytest.raises(GainsError, match=r"\[pid\].*unknown gain.*'kx'"):
        parse_table({**good, "pid": {"kp": 1, "ki": 1, "kd": 1, "kx": 1}}, "t.toml")
    with pytest.raises(GainsError, match=r"\[spid\].*missing gain.*'beta'"):
        parse_table({**good, "spid": {"kp": 1, "ki": 1, "kd": 1}}, "t.toml")
    with pytest.raises(GainsError, match=r"\[smc\].*gain eta must be > 0"):
        parse_table({**good, "smc": {"lam": 1, "k": 1, "eta": -1}}, "t.toml")


# ---- each law against hand-computed values ----------------------------------------------------
def test_pid_eq12_hand_values_and_integral_update():
    c = baselines.PID(dt=DT)
    c.set_state({"integral": [I0]})
    u = c.compute(*INPUTS, DT)
    expected = [
        40 * 0.5 + 0.5 * (0.1 + 0.5 * DT) + 0.2 * 1.0,
        40 * -1.0 + 0.5 * (-0.2 - 1.0 * DT) + 0.2 * 0.0,
        36.5 * 0.25 + 0.001 * (0.0 + 0.25 * DT) + 0.25 * 4.0,
        36.5 * 0.0 + 0.001 * (0.3 + 0.0 * DT) + 0.25 * -3.0,
    ]
    np.testing.assert_allclose(u, expected, rtol=1e-9)
    np.testing.assert_allclose(
        c.get_state()["integral"][0],
        [0.1 + 0.5 * DT, -0.2 - 1.0 * DT, 0.25 * DT, 0.3],
        rtol=1e-9,
    )


def test_spid_eq13_hand_values():
    c = baselines.SPID(dt=DT)
    c.set_state({"integral": [I0], "sync_integral": [J0]})
    u = c.compute(*INPUTS, DT)
    kp, ki, kd = [40, 40, 36.5, 36.5], [0.5, 0.5, 0.001, 0.001], [0.2, 0.2, 0.25, 0.25]
    integral = [I0[i] + E_STAR[i] * DT for i in range(4)]
    expected = [kp[i] * E_STAR[i] + ki[i] * integral[i] + kd[i] * DE_STAR[i] for i in range(4)]
    np.testing.assert_allclose(u, expected, rtol=1e-9)
    state = c.get_state()
    np.testing.assert_allclose(state["integral"][0], integral, rtol=1e-9)
    np.testing.assert_allclose(
        state["sync_integral"][0], [J0[i] + DELTA_E[i] * DT for i in range(4)], rtol=1e-9
    )


def test_smc_eq20_hand_values_per_sample():
    u = baselines.SMC(dt=DT).compute(*INPUTS, DT)
    T = DT  # derivatives per sample: e_dot -> e_dot*T, q_ddot_d -> q_ddot_d*T^2
    s = [270 * 0.5 + 1.0 * T, 270 * -1.0 + 0.0 * T, 250 * 0.25 + 4.0 * T, 240 * 0.0 - 3.0 * T]
    expected = [
        270 * 1.0 * T + 100 * T**2 + 0.2 * s[0] + 0.025,
        270 * 0.0 * T + 0.0 * T**2 + 0.18 * s[1] - 0.025,
        250 * 4.0 * T - 50 * T**2 + 0.15 * s[2] + 0.025,
        240 * -3.0 * T + 20 * T**2 + 0.2 * s[3] - 0.025,
    ]
    np.testing.assert_allclose(u, expected, rtol=1e-9)


def test_smc_eq20_hand_values_per_second():
    u = baselines.SMC(dt=DT, derivative_time_unit="second").compute(*INPUTS, DT)
    s = [135.0 + 1.0, -270.0, 62.5 + 4.0, -3.0]
    expected = [
        270 * 1.0 + 100 + 0.2 * s[0] + 0.025,
        0.0 + 0.0 + 0.18 * s[1] - 0.025,
        250 * 4.0 - 50 + 0.15 * s[2] + 0.025,
        240 * -3.0 + 20 + 0.2 * s[3] - 0.025,
    ]
    np.testing.assert_allclose(u, expected, rtol=1e-9)


def test_ssmc_eq31_hand_values_per_sample():
    c = baselines.SSMC(dt=DT)
    c.set_state({"sync_integral": [J0]})
    u = c.compute(*INPUTS, DT)
    T = DT
    lam, k, eta = [270, 270, 250, 240], [0.2, 0.18, 0.15, 0.2], 0.025
    ddq_d = [100.0, 0.0, -50.0, 20.0]
    ff = [2 * d for d in DELTA_DE]  # beta delta e_dot
    s2 = [lam[i] * E_STAR[i] + DE_STAR[i] * T for i in range(4)]  # eq 25
    assert [np.sign(v) for v in s2] == [1, -1, 1, -1]
    expected = [
        lam[i] * DE_STAR[i] * T + (ddq_d[i] + ff[i]) * T**2 + k[i] * s2[i] + eta * np.sign(s2[i])
        for i in range(4)
    ]
    np.testing.assert_allclose(u, expected, rtol=1e-9)


def test_boundary_layer_replaces_sign_by_saturation():
    phi = 0.01
    c = baselines.SMC(dt=DT, boundary_layer=phi)
    u = c.compute(*INPUTS, DT)
    T = DT
    # joints 1-3: |s| >> phi -> same as sign; joint 4: s = -3T = -0.003 -> sat = -0.3
    s4 = 240 * 0.0 - 3.0 * T
    u4 = 240 * -3.0 * T + 20 * T**2 + 0.2 * s4 + 0.025 * (s4 / phi)
    u_sign = baselines.SMC(dt=DT).compute(*INPUTS, DT)
    np.testing.assert_allclose(u[:3], u_sign[:3], rtol=1e-12)
    np.testing.assert_allclose(u[3], u4, rtol=1e-9)
    with pytest.raises(ValueError, match="boundary_layer"):
        baselines.SMC(boundary_layer=0.0)


def test_table1_smc_is_about_54e_plus_0_27_edot_close_to_pid():
    """Units reading: with derivatives per 1 ms sample, SMC ~ k*lambda e + (lambda+k)*dt e_dot."""
    z = np.zeros(4)
    smc = baselines.SMC(dt=DT)
    u_e = smc.compute(z, z, np.radians([1.0, 0, 0, 0]), z, z, DT)[0]  # e = 1 deg
    u_de = smc.compute(z, z, z, np.radians([1.0, 0, 0, 0]), z, DT)[0]  # e_dot = 1 deg/s
    assert u_e - 0.025 == pytest.approx(0.2 * 270)  # 54 V/deg vs PID Kp = 40
    assert u_de - 0.025 == pytest.approx((270 + 0.2) * DT)  # 0.27 V/(deg/s) vs PID Kd = 0.2


def test_sample_unit_law_is_the_second_unit_law_in_tau():
    """u_sample(lam, k, eta) = T^2 u_second(lam/T, k/T, eta/T^2): the same law in tau = t/T."""
    T = 2e-3
    g = table1("ssmc")
    per_sample = baselines.SSMC(dt=T)
    per_second = baselines.SSMC(
        dt=T,
        derivative_time_unit="second",
        lam=[v / T for v in g.lam],
        k=[v / T for v in g.k],
        eta=[v / T**2 for v in g.eta],
    )
    rng = np.random.default_rng(3)
    for _ in range(5):
        args = [rng.normal(scale=0.01, size=4) for _ in range(5)]
        np.testing.assert_allclose(
            per_sample.compute(*args, T), T**2 * per_second.compute(*args, T), rtol=1e-9
        )


# ---- sign conventions -----------------------------------------------------------------------
@pytest.mark.parametrize("name", baselines.CONTROLLERS)
def test_positive_error_gives_positive_command(name):
    z = np.zeros(4)
    for joint in range(4):
        bump = np.zeros(4)
        bump[joint] = np.radians(0.1)
        c = baselines.make(name)
        u = c.compute(z, z, bump, z, z, DT)  # e = q_d - q > 0 on one joint
        assert u[joint] > 0, (name, joint, u)
        c = baselines.make(name)
        u = c.compute(z, z, z, bump, z, DT)  # e_dot > 0 on one joint
        assert u[joint] > 0, (name, joint, u)
        c = baselines.make(name)
        u = c.compute(bump, z, bump + bump, z, z, DT)  # q ahead of zero, q_d further: e > 0
        assert u[joint] > 0, (name, joint, u)


@pytest.mark.parametrize("unit", ["sample", "second"])
@pytest.mark.parametrize("name", ["smc", "ssmc"])
def test_sliding_variable_obeys_s_dot_eq_minus_k_s_minus_eta_sign_s(name, unit):
    """Ideal plant q_ddot = u in the law's units (tau = t / T): s_dot = -k s - eta sign(s)."""
    rng = np.random.default_rng(11)
    c = baselines.make(name, dt=DT, derivative_time_unit=unit)
    T = DT if unit == "sample" else 1.0
    lam = np.array([270, 270, 250, 240.0])
    k = np.array([0.2, 0.18, 0.15, 0.2])
    beta = 2.0 if name == "ssmc" else 0.0
    J = np.zeros(4)
    for _ in range(5):
        q, dq, q_ref, dq_ref, ddq_ref = (rng.normal(scale=0.02, size=4) for _ in range(5))
        u = c.compute(q, dq, q_ref, dq_ref, ddq_ref, DT)
        e, de = np.degrees(q_ref - q), np.degrees(dq_ref - dq)
        J = J + ring_laplacian(e) * DT
        e_star = e + beta * J  # eq 10
        de_star = de + beta * ring_laplacian(e)  # eq 11
        ff = beta * ring_laplacian(de)
        s = lam * e_star + de_star * T  # eq 25 (eq 14 for beta = 0), per unit tau
        # s_dot = lam x_dot + x_ddot with x_ddot = (q_ddot_d + ff) T^2 - q_ddot_tau, q_ddot_tau = u
        s_dot = lam * de_star * T + (np.degrees(ddq_ref) + ff) * T**2 - u
        np.testing.assert_allclose(s_dot, -k * s - 0.025 * np.sign(s), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("name", "unit", "overrides", "h_tau", "steps"),
    [
        ("smc", "sample", {}, 2e-3, 11000),
        ("ssmc", "sample", {}, 2e-3, 11000),
        ("smc", "second", {"k": 20.0, "eta": 5.0}, 1e-4, 2500),
        ("ssmc", "second", {"k": 20.0, "eta": 5.0}, 1e-4, 2500),
    ],
)
def test_lyapunov_v_is_non_increasing_until_the_chattering_band(
    name, unit, overrides, h_tau, steps
):
    """Eqs 21-24 / 32-35 with d = 0: closed loop on q_ddot = u, zero-order hold of step h."""
    T = DT if unit == "sample" else 1.0
    h = h_tau * T  # integration step in s, small against 1/lambda in the law's time unit
    c = baselines.make(name, dt=DT, derivative_time_unit=unit, **overrides)
    lam = np.array([270, 270, 250, 240.0])
    eta = overrides.get("eta", 0.025)
    beta = 2.0 if name == "ssmc" else 0.0
    w = 2 * np.pi * 0.5

    def ref(t):  # 5 deg, 0.5 Hz sinusoids about 20..23 deg, in rad
        a = np.radians(5.0)
        return (
            np.radians([20.0, 21.0, 22.0, 23.0]) + a * np.sin(w * t),
            np.full(4, a * w * np.cos(w * t)),
            np.full(4, -a * w * w * np.sin(w * t)),
        )

    q_ref, dq_ref, _ = ref(0.0)
    q = q_ref - np.radians([0.01, -0.005, 0.008, 0.0])
    dq = dq_ref.copy()
    J = np.zeros(4)
    V, s_max = [], []
    for n in range(steps):
        q_ref, dq_ref, ddq_ref = ref(n * h)
        u = c.compute(q, dq, q_ref, dq_ref, ddq_ref, h)
        e, de = np.degrees(q_ref - q), np.degrees(dq_ref - dq)
        J = J + ring_laplacian(e) * h
        s = lam * (e + beta * J) + (de + beta * ring_laplacian(e)) * T  # eq 14 / eq 25
        V.append(0.5 * s @ s)  # eq 22 / eq 33
        s_max.append(np.abs(s).max())
        acc = np.radians(u) / T**2  # plant q_ddot = u in deg per tau^2 (eq 6, d = 0)
        q = q + dq * h + 0.5 * acc * h * h
        dq = dq + acc * h
    V, s_max = np.array(V), np.array(s_max)
    band = 2 * eta * h_tau  # one hold step of the switching term
    inside = np.flatnonzero(s_max <= band)
    assert inside.size, f"never reached the band: min max|s| = {s_max.min()}"
    first = inside[0]
    assert V[first] < 1e-6 * V[0]
    dV = np.diff(V[: first + 1])
    assert np.all(dV <= 1e-12 * V[:first]), f"V increased at step {np.argmax(dV > 0)}"
    assert np.all(s_max[first:] <= band), "left the chattering band"


# ---- beta = 0 reduces the synchronous laws to their plain ones ---------------------------------
@pytest.mark.parametrize(("sync", "plain"), [("spid", "pid"), ("ssmc", "smc")])
def test_beta_zero_equals_the_uncoupled_law_exactly(sync, plain):
    a = baselines.make(sync, beta=0.0)
    b = baselines.make(plain)
    rng = np.random.default_rng(5)
    for _ in range(20):
        args = [rng.normal(scale=0.05, size=4) for _ in range(5)]
        np.testing.assert_array_equal(a.compute(*args, DT), b.compute(*args, DT))
    # and with the Table 1 beta = 2 they do differ
    c = baselines.make(sync)
    args = [rng.normal(scale=0.05, size=4) for _ in range(5)]
    assert not np.allclose(c.compute(*args, DT), baselines.make(plain).compute(*args, DT))


# ---- u -> action, predict ---------------------------------------------------------------------
def test_u_to_action_normalizes_by_full_scale_and_clips():
    a = u_to_action(np.array([-20.0, -4.0, 0.0, 9.0]), 8.0)
    assert a.dtype == np.float32
    np.testing.assert_array_equal(a, [-1.0, -0.5, 0.0, 1.0])
    np.testing.assert_array_equal(
        u_to_action(np.array([-20.0, 4.0]), 8.0, 0.5), np.float32([-0.5, 0.25])
    )
    c = baselines.PID()
    assert c.full_scale_volts == load().command_full_scale_volts == 8.0
    # +-8 V = +-1 under the rig's authority (the command full scale, 1.3 N*m)
    np.testing.assert_allclose(
        c.to_action(np.array([2.0, -2.0, 8.0, -8.0])), [0.25, -0.25, 1.0, -1.0], rtol=1e-6
    )
    f = np.float32(1.3 / 3.8)  # the "peak" what-if: an action of 1 = the drives' 3.8 N*m
    what_if = baselines.PID(action_torque=load().peak_torque)
    np.testing.assert_allclose(
        what_if.to_action(np.array([2.0, -2.0, 8.0, -8.0])),
        [0.25 * f, -0.25 * f, f, -f],
        rtol=1e-6,
    )


@pytest.mark.parametrize("name", baselines.CONTROLLERS)
def test_predict_single_matches_compute_and_action_map(name):
    obs = obs_from(*INPUTS)
    c = baselines.make(name, dt=DT)
    twin = baselines.make(name, dt=DT)
    sentinel = object()
    action, state = c.predict(obs, state=sentinel, episode_start=True)
    assert state is sentinel
    assert action.shape == (4,) and action.dtype == np.float32
    args = [
        obs[s].astype(np.float64)
        for s in (
            obs_layout.Q,
            obs_layout.DQ,
            obs_layout.Q_REF,
            obs_layout.DQ_REF,
            obs_layout.DDQ_REF,
        )
    ]
    u = twin.compute(*args, DT)
    # 8 V = an action of 1 (the rig's authority is the command full scale)
    np.testing.assert_array_equal(action, np.clip(u / 8.0, -1, 1).astype(np.float32))


@pytest.mark.parametrize("name", ["pid", "spid", "ssmc"])
def test_predict_batch_keeps_per_row_state_and_resets_only_started_rows(name):
    rng = np.random.default_rng(7)
    n = 3
    c = baselines.make(name, dt=DT)
    twins = [baselines.make(name, dt=DT) for _ in range(n)]

    def step(starts):
        rows = [obs_from(*(rng.normal(scale=0.01, size=4) for _ in range(5))) for _ in range(n)]
        actions, _ = c.predict(np.stack(rows), episode_start=np.array(starts))
        assert actions.shape == (n, 4) and actions.dtype == np.float32
        for i, twin in enumerate(twins):
            if starts[i]:
                twin.reset()
            expected, _ = twin.predict(rows[i])
            np.testing.assert_array_equal(actions[i], expected)

    step([True, True, True])
    for _ in range(4):
        step([False, False, False])
    before = c.get_state()
    step([False, True, False])  # only row 1 restarts
    after = c.get_state()
    for key in after:
        assert after[key].shape == (n, 4)
        fresh = twins[1].get_state()[key][0]
        np.testing.assert_array_equal(after[key][1], fresh)
        assert not np.allclose(after[key][0], fresh)  # row 0 kept its history
        assert not np.array_equal(after[key][0], before[key][0])  # and advanced


def test_reset_zeroes_the_state():
    c = baselines.SPID()
    c.predict(np.stack([obs_from(*INPUTS)] * 2))
    assert any(np.any(v != 0) for v in c.get_state().values())
    c.reset()
    for v in c.get_state().values():
        np.testing.assert_array_equal(v, np.zeros((1, 4)))


class DoubleIntegratorEnv(gym.Env):
    """Four decoupled double integrators q_ddot = a * action, reference constant, 28-float obs."""

    dt = 1e-3
    gain = 200.0  # rad/s^2 at full action

    def __init__(self, length: int = 150):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_layout.SIZE,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.length = length

    def _obs(self):
        z = np.zeros(4)
        return obs_from(self.q, self.dq, self.q_ref, z, z)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.q_ref = np.full(4, 0.4)
        self.q = self.q_ref - self.np_random.uniform(0.005, 0.01, size=4) * np.array([1, -1, 1, -1])
        self.dq = np.zeros(4)
        self.n = 0
        return self._obs(), {}

    def step(self, action):
        acc = self.gain * np.clip(np.asarray(action, dtype=np.float64), -1, 1)
        self.q = self.q + self.dq * self.dt + 0.5 * acc * self.dt**2
        self.dq = self.dq + acc * self.dt
        self.n += 1
        reward = -float(np.abs(self.q_ref - self.q).sum())
        return self._obs(), reward, False, self.n >= self.length, {}


class ZeroPolicy:
    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 4), dtype=np.float32), state


@pytest.mark.parametrize("name", baselines.CONTROLLERS)
def test_sb3_evaluate_policy_accepts_a_controller(name):
    def make_env():
        env = DoubleIntegratorEnv()
        env.reset(seed=0)
        return env

    venv = DummyVecEnv([make_env, make_env])
    venv.seed(0)
    rewards, lengths = evaluate_policy(
        baselines.make(name, dt=DoubleIntegratorEnv.dt),
        venv,
        n_eval_episodes=4,
        return_episode_rewards=True,
        warn=False,
    )
    venv.seed(0)
    idle, _ = evaluate_policy(
        ZeroPolicy(), venv, n_eval_episodes=4, return_episode_rewards=True, warn=False
    )
    assert lengths == [150] * 4
    assert np.mean(rewards) > 0.2 * np.mean(idle)  # tracking error < 1/5 of doing nothing


# ---- bad inputs -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", baselines.CONTROLLERS)
def test_bad_inputs_raise_value_error_naming_the_argument_and_keep_state(name):
    c = baselines.make(name)
    c.compute(*INPUTS, DT)
    before = c.get_state()
    z = np.zeros(4)
    nan = np.array([0.0, np.nan, 0.0, 0.0])
    bad_compute = [
        ((np.zeros(3), z, z, z, z, DT), "^q must have shape"),
        ((z, nan, z, z, z, DT), "^dq must be finite"),
        ((z, z, np.zeros((2, 4)), z, z, DT), "^q_ref must have the shape of q"),
        ((z, z, z, np.array([0, 0, np.inf, 0]), z, DT), "^dq_ref must be finite"),
        ((z, z, z, z, "abc", DT), "^ddq_ref must be numeric"),
        ((z, z, z, z, z, 0.0), "^dt must be finite and > 0"),
        ((z, z, z, z, z, -1e-3), "^dt must be finite and > 0"),
        ((z, z, z, z, z, float("nan")), "^dt must be finite and > 0"),
        ((z, z, z, z, z, True), "^dt must be a number"),
    ]
    for args, message in bad_compute:
        with pytest.raises(ValueError, match=message):
            c.compute(*args)
    obs = obs_from(*INPUTS)
    bad_predict = [
        ((np.zeros(27),), {}, "^observation must have shape"),
        ((np.zeros((2, 3, 28)),), {}, "^observation must have shape"),
        ((np.full(28, np.nan),), {}, "^observation must be finite"),
        ((np.stack([obs, obs]),), {"episode_start": [True]}, "^episode_start must have shape"),
        ((np.stack([obs, obs]),), {"episode_start": [2, 0]}, "^episode_start must be booleans"),
    ]
    for args, kwargs, message in bad_predict:
        with pytest.raises(ValueError, match=message):
            c.predict(*args, **kwargs)
    after = c.get_state()
    assert after.keys() == before.keys()
    for key in before:
        np.testing.assert_array_equal(after[key], before[key])


def test_invalid_options_are_refused():
    with pytest.raises(ValueError, match="derivative_time_unit"):
        baselines.SMC(derivative_time_unit="minute")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dt"):
        baselines.PID(dt=0.0)
    with pytest.raises(ValueError, match="state must have keys"):
        baselines.PID().set_state({"sync_integral": [[0, 0, 0, 0]]})


# ---- registry ---------------------------------------------------------------------------------
def test_registry_makes_the_four_controllers_case_insensitively():
    assert baselines.CONTROLLERS == ("pid", "spid", "smc", "ssmc")
    classes = {
        "pid": baselines.PID,
        "spid": baselines.SPID,
        "smc": baselines.SMC,
        "ssmc": baselines.SSMC,
    }
    labels = {"pid": "PID", "spid": "SPID", "smc": "SMC", "ssmc": "SSMC"}
    for name in baselines.CONTROLLERS:
        c = baselines.make(name.upper(), dt=2e-3, description=load())
        assert type(c) is classes[name]
        assert c.dt == 2e-3
        assert c.display_name == labels[name] == baselines.display_name(name)
    assert baselines.make("pid", kp=7).gains.kp == (7.0,) * 4
    with pytest.raises(ValueError, match=r"unknown controller 'lqr'.*pid, spid, smc, ssmc"):
        baselines.make("lqr")
    with pytest.raises(TypeError, match="bogus"):
        baselines.make("smc", bogus=1)


def test_register_adds_a_controller(monkeypatch):
    monkeypatch.setattr(registry.REGISTRY, "_runtime", {})

    def factory(dt=1e-3, description=None, **overrides):
        return baselines.PID(
            PIDGains(kp=1, ki=1, kd=1), dt=dt, description=description, **overrides
        )

    baselines.register("MyPID", factory, display_name="My PID")
    assert "mypid" in baselines.names()
    assert baselines.display_name("mypid") == "My PID"
    assert baselines.make("mypid").gains.kp == (1.0,) * 4
    with pytest.raises(ValueError, match="already registered"):
        baselines.register("mypid", factory)
    with pytest.raises(ValueError, match="already registered"):  # an entry point's name
        baselines.register("ctc", factory)
    baselines.register("mypid", baselines.SMC, replace=True)
    assert isinstance(baselines.make("mypid"), baselines.SMC)
    assert baselines.display_name("mypid") == "SMC"  # taken from the factory
    assert baselines.CONTROLLERS == ("pid", "spid", "smc", "ssmc")


@pytest.mark.parametrize("name", ["pid", "spid", "smc", "ssmc"])
def test_the_single_observation_kernel_equals_the_general_path_bit_for_bit(name):
    """predict of one observation runs baselines.kernels.predict_one; a batch of one runs the
    general path (the same kernels through the classes): actions and states must be equal."""
    rng = np.random.default_rng(7)
    fast, general = baselines.make(name), baselines.make(name)
    base = np.zeros(obs_layout.SIZE)
    base[obs_layout.Q] = base[obs_layout.Q_REF] = 0.4
    for k in range(500):
        obs = (base + rng.normal(0.0, 0.01, obs_layout.SIZE)).astype(np.float32)
        start = np.array([k == 250])  # an episode restart halfway
        a, _ = fast.predict(obs, episode_start=start)
        b, _ = general.predict(obs[None], episode_start=start)
        np.testing.assert_array_equal(a, b[0])
    sa, sb = fast.get_state(), general.get_state()
    assert set(sa) == set(sb) and all(np.array_equal(sa[k], sb[k]) for k in sa)
    with pytest.raises(ValueError, match="finite"):
        fast.predict(np.full(obs_layout.SIZE, np.nan, dtype=np.float32))


@pytest.mark.parametrize("name", ["pid", "spid", "smc", "ssmc"])
def test_make_loads_the_compiled_law_and_leaves_the_state_zero(name):
    """An episode's first step must not load numba code (~10 ms, twice a rig's 5 ms
    watchdog): make() does it, and the warm-up leaves no trace in the controller's state."""
    from baselines import controller as controller_mod

    ctrl = baselines.make(name, dt=1e-3)
    assert controller_mod._LOADED.get(type(ctrl)) is True
    for value in ctrl.get_state().values():
        np.testing.assert_array_equal(value, 0.0)
