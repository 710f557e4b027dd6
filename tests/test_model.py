"""Physical checks of the parameter sets and the assembled model."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ambujax import model as M
from ambujax import modes
from ambujax import params as P

CASES = [("isolated", "nominal"), ("isolated", "table5"), ("nonisolated", "nominal"),
         ("nonisolated", "table5")]


@pytest.mark.parametrize("config,load", CASES)
def test_matrices_symmetric_and_definite(config, load):
    m = M.build_model(P.load_case(load), config)
    mass, c, k = (np.asarray(a) for a in (m.mass, m.damping, m.stiffness))
    for a in (mass, c, k):
        np.testing.assert_allclose(a, a.T, rtol=0, atol=1e-9 * np.abs(a).max())
    assert np.linalg.eigvalsh(mass).min() > 0
    assert np.linalg.eigvalsh(k).min() > -1e-9 * np.abs(k).max()
    assert np.linalg.eigvalsh(c).min() > -1e-9 * np.abs(c).max()


def test_total_mass_and_combined_cg():
    p = P.Params()
    body = P.body_rigid_body(p)
    comp = P.nominal_compartment_rigid_body(p)
    tot = P.combine(body, comp)
    assert float(tot.mass) == pytest.approx(3500.0)
    # Table 2: CG 3.281 m behind the front axle, 0.712 m from the right, 0.714 m from the left.
    assert float(-tot.x) == pytest.approx(3.281)
    assert float(tot.y + 0.5 * p.geometry.track) == pytest.approx(0.712)  # to the right wheels
    assert float(0.5 * p.geometry.track - tot.y) == pytest.approx(0.714)  # to the left wheels
    # The rigid 7-DOF body carries the sum of the masses.
    m7 = M.build_model(p, "nonisolated")
    assert float(m7.mass[4, 4]) == pytest.approx(3500.0)


def test_air_spring_paper_value_and_level_control():
    p = P.Params()
    ka = np.asarray(P.air_spring_stiffness(p))
    np.testing.assert_allclose(ka, 8680.6, rtol=1e-4)  # the paper's value, 1105 kg / 4 corners
    loaded = P.table5()
    loads = np.asarray(P.air_spring_loads(loaded))
    comp = P.compartment_rigid_body(loaded)
    xm, ym = (np.asarray(v) for v in P.avi_mounts(loaded))
    w = float(comp.mass) * 9.81
    assert loads.sum() == pytest.approx(w)
    assert (loads * xm).sum() == pytest.approx(w * float(comp.x))  # pitch moment balanced
    assert (loads * ym).sum() == pytest.approx(w * float(comp.y))  # roll moment balanced
    # CG moved forward and right: the front-right spring carries most.
    assert np.argmax(loads) == 1


def test_table5_load_case():
    p = P.table5()
    comp = P.compartment_rigid_body(p)
    xc, yc = P.avi_centre(p)
    assert float(comp.mass) == pytest.approx(1183.0)
    assert float(comp.x - xc) == pytest.approx(0.03975, abs=1e-9)
    assert float(comp.y - yc) == pytest.approx(-0.0239, abs=1e-9)
    # Table 5's front arm a2 = 1.44 m from the new CG to the front AVI row.
    xm, _ = P.avi_mounts(p)
    assert float(xm[0] - comp.x) == pytest.approx(1.44, abs=1e-6)
    # Parallel-axis theorem against a brute-force point-mass cloud.
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 2)) * [0.8, 0.4]
    mass = rng.uniform(0.1, 1.0, size=2000)
    half = len(pts) // 2

    def body_of(idx):
        m = mass[idx]
        x, y = pts[idx, 0], pts[idx, 1]
        xg, yg = (m * x).sum() / m.sum(), (m * y).sum() / m.sum()
        return P.RigidBody(m.sum(), xg, yg, (m * (x - xg) ** 2).sum(), (m * (y - yg) ** 2).sum(),
                           (m * (x - xg) * (y - yg)).sum())

    whole = body_of(slice(None))
    joined = P.combine(body_of(slice(0, half)), body_of(slice(half, None)))
    for f in ("mass", "x", "y", "i_yy", "i_xx", "i_xy"):
        assert float(getattr(joined, f)) == pytest.approx(float(getattr(whole, f)), rel=1e-10)


def test_stiff_avi_converges_to_nonisolated():
    base = P.Params()
    f7 = np.asarray(modes.undamped_frequencies(M.build_model(base, "nonisolated")))
    errs = []
    for v0 in (1e-5, 1e-6, 1e-7):
        p = eqx.tree_at(lambda q: q.air_spring.volume, base, v0)
        f10 = np.asarray(modes.undamped_frequencies(M.build_model(p, "isolated")))
        errs.append(np.max(np.abs(f10[:7] / f7 - 1)))
    assert errs[-1] < 0.005
    assert errs[0] > errs[1] > errs[2]  # converging, not merely close
    # The damped eigenvalues converge too: the 14 slowest poles of the stiff isolated model.
    p = eqx.tree_at(lambda q: q.air_spring.volume, base, 1e-7)
    l7 = np.sort_complex(np.linalg.eigvals(np.asarray(M.state_space(
        M.build_model(base, "nonisolated")).a)))
    l10 = np.linalg.eigvals(np.asarray(M.state_space(M.build_model(p, "isolated")).a))
    l10 = np.sort_complex(l10[np.argsort(np.abs(l10))[:14]])
    np.testing.assert_allclose(l10, l7, rtol=0.005)


@pytest.mark.parametrize("config,load", CASES)
def test_constant_road_lift_moves_every_point(config, load):
    p = P.load_case(load)
    m = M.build_model(p, config)
    ss = M.state_space(m)
    h = 0.037
    x_ss = -np.linalg.solve(np.asarray(ss.a), np.asarray(ss.b_r) @ np.full(4, h))
    q = x_ss[: m.n_dof]
    rng = np.random.default_rng(1)
    xs, ys = rng.uniform(-4.5, 0.5, 6), rng.uniform(-0.8, 0.8, 6)
    rows = [M.point_rows(m, p, xs, ys, on="body"), m.wheel_rows, m.patient_rows,
            m.comp_mount_rows, M.point_rows(m, p, xs, ys, on="compartment")]
    for r in rows:
        np.testing.assert_allclose(np.asarray(r) @ q, h, rtol=1e-9)
    np.testing.assert_allclose(x_ss[m.n_dof:], 0.0, atol=1e-12)  # at rest


def test_motor_force_is_internal():
    """Constant motor forces act between body and compartment: the net tyre force stays zero
    and the AVI stroke grows by F / K_a under a heave force on all four."""
    p = P.Params()
    m = M.build_model(p, "isolated")
    ss = M.state_space(m)
    u = np.array([100.0, -40.0, 70.0, 20.0])
    x_ss = -np.linalg.solve(np.asarray(ss.a), np.asarray(ss.b_u) @ u)
    tyre = M.tyre_force_output(m)(jnp.asarray(x_ss), jnp.asarray(u), jnp.zeros(4))
    assert abs(float(jnp.sum(tyre))) < 1e-9 * np.abs(u).sum()
    u4 = np.full(4, 50.0)
    x4 = -np.linalg.solve(np.asarray(ss.a), np.asarray(ss.b_u) @ u4)
    stroke = np.asarray(m.stroke_rows) @ x4[: m.n_dof]
    np.testing.assert_allclose(stroke, 50.0 / np.asarray(P.air_spring_stiffness(p)), rtol=1e-9)
    # Non-isolated: the motors do not exist.
    m7 = M.build_model(p, "nonisolated")
    assert np.all(np.asarray(m7.b_force) == 0)


def test_modes_report_both_configs():
    for config in ("nonisolated", "isolated"):
        ms = modes.modes(M.build_model(P.Params(), config))
        freqs = [d["frequency_hz"] for d in ms]
        assert freqs == sorted(freqs)
        for d in ms:
            assert 0 < d["damping_ratio"] <= 1 and d["frequency_hz"] > 0
            assert 0 < d["energy_share"] <= 1
        dominant = {d["dominant_dof"] for d in ms}
        assert "z_b" in dominant and dominant & {"z_w_fl", "z_w_fr"}  # body bounce, front hop
        if config == "isolated":
            # The compartment's heave on its air springs, near sqrt(4 K_a / M_pc) = 0.89 Hz.
            heave = [d for d in ms if d["dominant_dof"] == "z_c"]
            assert heave and 0.6 < heave[0]["frequency_hz"] < 1.0


def test_grad_of_frequency_matches_finite_differences():
    def f(v0, m_pc, wheelbase):
        p = P.Params()
        p = eqx.tree_at(lambda q: (q.air_spring.volume, q.compartment.mass,
                                   q.geometry.wheelbase), p, (v0, m_pc, wheelbase))
        return jnp.sum(modes.undamped_frequencies(M.build_model(p, "isolated"))[:8])

    args = (0.00724994, 1105.0, 4.36375)
    g = jax.grad(f, argnums=(0, 1, 2))(*args)
    for i, gi in enumerate(g):
        h = 1e-6 * args[i]
        up = list(args); dn = list(args)
        up[i] += h; dn[i] -= h
        fd = (f(*up) - f(*dn)) / (2 * h)
        assert float(gi) == pytest.approx(float(fd), rel=1e-6)


def _replace(path, value):
    return eqx.tree_at(path, P.Params(), value)


@pytest.mark.parametrize("path,value,match", [
    (lambda p: p.compartment.mass, 0.0, r"compartment.mass = 0.0 .* > 0"),
    (lambda p: p.body.mass, -5.0, r"body.mass .* > 0"),
    (lambda p: p.body.wheel_mass, 0.0, r"body.wheel_mass"),
    (lambda p: p.air_spring.volume, 0.0, r"air_spring.volume .* > 0"),
    (lambda p: p.air_spring.volume, -1e-3, r"air_spring.volume"),
    (lambda p: p.suspension.k_front, -1.0, r"suspension.k_front .* > 0"),
    (lambda p: p.suspension.c_rear, -1.0, r"suspension.c_rear .* >= 0"),
    (lambda p: p.tyres.k_rear, float("nan"), r"tyres.k_rear = nan is not finite"),
    (lambda p: p.air_spring.damping, float("inf"), r"air_spring.damping = inf is not finite"),
    (lambda p: p.geometry.avi_length, 4.0, r"outside the wheelbase"),
    (lambda p: p.geometry.avi_front, -0.5, r"outside the wheelbase"),
    (lambda p: p.geometry.avi_width, 2.2, r"outside the track"),
    (lambda p: p.geometry.a1, 5.0, r"geometry.a1 .* between the axles"),
    (lambda p: p.compartment.payload_mass, jnp.array([-1.0]), r"payload_mass .* >= 0"),
])
def test_bad_parameters_raise(path, value, match):
    with pytest.raises(ValueError, match=match):
        M.build_model(_replace(path, value), "isolated")


def test_payload_outside_rectangle_and_shapes():
    with pytest.raises(ValueError, match="outside the AVI rectangle"):
        P.validate(P.with_payload(P.Params(), 900.0, 4.0, 0.0))  # CG 1.80 m forward
    with pytest.raises(ValueError, match="one shape"):
        P.with_payload(P.Params(), [1.0, 2.0], [0.0], [0.0])
    with pytest.raises(ValueError, match="unknown config 'half'"):
        M.build_model(P.Params(), "half")
    with pytest.raises(ValueError, match="unknown load case 'heavy'; choose one of nominal"):
        P.load_case("heavy")


def test_build_model_vmaps_over_loads_and_jits():
    loads = jnp.array([0.0, 78.0, 150.0])
    base = P.table5()

    def heave_freq(m):
        p = eqx.tree_at(lambda q: q.compartment.payload_mass, base, m[None])
        return modes.undamped_frequencies(M.build_model(p, "isolated"))

    batched = jax.jit(jax.vmap(heave_freq))(loads)
    looped = jnp.stack([heave_freq(m) for m in loads])
    np.testing.assert_allclose(batched, looped, rtol=1e-12)
