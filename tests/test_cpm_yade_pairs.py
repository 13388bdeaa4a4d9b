"""Two-sphere scenarios T1-T9 replayed against YADE 2023.02a's per-step contact state.

Kinematics as in YADE's scenario scripts: both spheres are kinematic; sphere 2's velocity for step k
is set before the step, so the law sees the geometry after k increments and the velocity of
increment k (this is why the shear strain at step 0 of T5 is already nonzero).
"""
import gzip
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm
from jaxdem_pod.dem import slots as sl

FIXTURES = Path(__file__).parent / "fixtures" / "yade_pairs"
SCENARIOS = json.loads(gzip.open(FIXTURES / "scenarios.json.gz").read())
NAMES = sorted(k for k in SCENARIOS["scenarios"])


def _material(m):
    return cpm.CpmMaterial(
        density=m["density"], young=m["young"], poisson=m["poisson"], sigma_t=m["sigmaT"],
        friction_angle=m["frictionAngle"], eps_crack_onset=m["epsCrackOnset"],
        rel_ductility=m["relDuctility"], equiv_strain_shear_contrib=m.get("equivStrainShearContrib", 0.0),
        dam_law=int(m.get("damLaw", 1)),
    )


def replay(name):
    sc = SCENARIOS["scenarios"][name]
    dt = SCENARIOS["dt"]
    r1, r2 = sc["r"]
    d0 = sc["gap"] * (r1 + r2)
    m1, m2 = (_material(m) for m in sc["mats"])
    const = cpm.mix_materials(m1, m2)
    opts = cpm.LawOptions(eps_soft=sc["law"].get("epsSoft", 1.0), rel_kn_soft=sc["law"].get("relKnSoft", 0.3))
    incs = np.concatenate([np.tile(np.array(p["increment_over_d0"]) * d0, (p["steps"], 1)) for p in sc["path"]])
    n = len(json.loads(gzip.open(FIXTURES / f"{name}.json.gz").read())["rows"])
    incs = incs[:n]
    # Geometry at step k: YADE's position after k leapfrog moves x += v dt with v = increment / dt,
    # accumulated in float64 as YADE does (borderline creations and removals depend on it).
    # T6 teleports sphere 2 after step 0.
    vel = incs / dt
    pos = np.zeros((n, 3))
    x = np.array([d0, 0.0, 0.0])
    for k in range(n):
        if k == 1 and sc["reset"] and "teleport" in sc:
            x = np.array([sc["teleport"], 0.0, 0.0])
        pos[k] = x
        x = x + vel[k] * dt
    pos -= np.array([d0, 0.0, 0.0])
    slots = sl.make_slots(np.array([[0, 0, 0], [d0, 0, 0]]), np.array([r1, r2]), [0], [1])
    factors = np.full(n, 1.5)
    if sc["reset"]:
        factors[1:] = 1.0

    def step(hist, xs):
        w, dv, f, k = xs
        out, hist = cpm.CpmLaw()(const, opts, m1, slots, hist, sl.split3(w[None]), sl.split3(dv[None]), dt, k, f)
        first = lambda v: sl.stack3(v)[0]  # noqa: E731
        return hist, (first(out.force), out.eps_n[0], out.sigma_n[0], first(out.sigma_t), out.omega[0],
                      out.active[0], hist.kappa[0], first(hist.eps_t), first(hist.eps_t_pl), hist.l0[0], hist.cohesive[0])

    xs = (jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(factors), jnp.arange(n))
    _, outs = jax.lax.scan(step, sl.empty_history(slots), xs)
    keys = ("F1", "epsN", "sigmaN", "sigmaT", "omega", "real", "kappaD", "epsT", "epsTPl", "L0", "coh")
    return dict(zip(keys, (np.asarray(o) for o in outs)))


@pytest.mark.parametrize("name", NAMES)
def test_pair_scenario_matches_yade(name):
    rows = json.loads(gzip.open(FIXTURES / f"{name}.json.gz").read())["rows"]
    ours = replay(name)
    real = np.array([r["real"] for r in rows])
    np.testing.assert_array_equal(ours["real"], real, err_msg="contact life cycle differs")
    live = np.flatnonzero(real)
    assert live.size > 0
    np.testing.assert_array_equal(ours["coh"][live], [rows[k]["coh"] for k in live])
    # Errors are normalised by the scenario's peak of the quantity's family, so that an all-zero
    # YADE component (e.g. sigmaT in pure tension) is compared against the stress scale, not 0.
    families = {"F1": ("F1",), "sigmaN": ("sigmaN", "sigmaT"), "sigmaT": ("sigmaN", "sigmaT"),
                "epsN": ("epsN", "epsT", "kappaD"), "epsT": ("epsN", "epsT", "kappaD"),
                "kappaD": ("epsN", "epsT", "kappaD"), "epsTPl": ("epsN", "epsT", "kappaD"),
                "omega": ("omega",), "L0": ("L0",)}
    ref = {key: np.array([rows[k][key] for k in live], dtype=float) for key in families}
    for key, family in families.items():
        scale = max(np.max(np.abs(ref[f])) for f in family)
        scale = scale if scale > 0 else 1.0
        err = np.max(np.abs(ours[key][live] - ref[key])) / scale
        assert err <= 1e-9, f"{name} {key}: max error {err:.3e} of peak {scale:.3e}"


def test_hand_values_t1():
    """T1 at k = 150 (eps = 3e-4 on the exponential envelope) against the closed form of cpm-law 2.2."""
    ours = replay("T1_tension_unload")
    eps0, epsf, E = 1e-4, 3e-3, 24e9
    omega = 1 - (eps0 / 3e-4) * np.exp(-(3e-4 - eps0) / epsf)
    assert ours["omega"][150] == pytest.approx(omega, rel=1e-9)
    assert ours["sigmaN"][150] == pytest.approx((1 - omega) * E * 3e-4, rel=1e-8)
    assert ours["F1"][150][0] == pytest.approx((1 - omega) * E * 3e-4 * np.pi * 1e-6, rel=1e-8)
    # Unloading to zero strain returns to the origin (secant damage): no force at k = 300.
    assert abs(ours["F1"][300][0]) < 1e-9
    # Compression carries full stiffness whatever the damage.
    assert ours["sigmaN"][450] == pytest.approx(E * -3e-4, rel=1e-8)
