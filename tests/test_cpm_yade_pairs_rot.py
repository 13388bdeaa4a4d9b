"""Two-sphere scenarios R1-R7 with rotations (docs/rotations.md section 5), replayed through the
engine's own step (`dynamics.internal_force` at `force_inputs`, and `leapfrog_step` of a model with rotations) against YADE 2023.02a's per-step state.

The drive: YADE's blocked DOFs are prescribed DOFs here. Their displacement at step k is the table
of YADE's own positions (pos after step k - 1; the drive's accumulated float64 positions), and
their rotation r theta the sum of r omega dt of YADE's prescribed spins, so the force at step k sees
(u_p(t_{k+1}) - u_p(t_k)) / dt, YADE's velocity of step k up to rounding (the engine's convention,
`dynamics.prescribed_motion`). Free DOFs (R1, R3, R4, R6) are integrated by the engine from the
fixture's initial velocities.
"""
import gzip
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy
from jaxdem_pod.dem import slots as sl
from jaxdem_pod.pytree import pytree_dataclass

FIXTURES = Path(__file__).parent / "fixtures" / "yade_pairs_rot"
SCENARIOS = json.loads(gzip.open(FIXTURES / "scenarios.json.gz").read())
NAMES = sorted(SCENARIOS["scenarios"])
PAD = 561  # every scenario's table padded to one length: one compiled replay for all


@pytree_dataclass
class TabulatedMotion:
    """Prescribed DOFs that follow a table: u_p(t_k) = table[k] ([K, 6N], m), the rest free."""

    prescribed: jax.Array
    table: jax.Array
    dt: float

    def displacement(self, t):
        k = jnp.clip(jnp.round(t / self.dt).astype(jnp.int32), 0, self.table.shape[0] - 1)
        return self.table[k]


def _effective_material(mats):
    """One material whose self-mixing gives Ip2's mix of the two (every mixed constant is a mean,
    and the mean of equal values is exact)."""
    mean = lambda key: 0.5 * (mats[0][key] + mats[1][key])  # noqa: E731
    assert mats[0]["density"] == mats[1]["density"]
    return cpm.CpmMaterial(density=mats[0]["density"], young=mean("young"), poisson=mean("poisson"),
                           sigma_t=mean("sigmaT"), friction_angle=mean("frictionAngle"),
                           eps_crack_onset=mean("epsCrackOnset"), rel_ductility=mean("relDuctility"))


def _setup(name):
    sc = SCENARIOS["scenarios"][name]
    data = json.loads(gzip.open(FIXTURES / f"{name}.json.gz").read())
    rows, dt = data["rows"], SCENARIOS["dt"]
    r = np.array(sc["r"])
    direction = np.array(sc["direction"], float)
    direction /= np.linalg.norm(direction)
    x0 = np.stack([np.zeros(3), sc["gap"] * r.sum() * direction])
    blocked = np.array([[c in s["blocked"] for c in "xyz"] for s in sc["spheres"]]
                       + [[c in s["blocked"] for c in "XYZ"] for s in sc["spheres"]]).reshape(-1)
    n = len(rows)
    table = np.zeros((PAD, 12))
    pos = np.array([[row["pos1"], row["pos2"]] for row in rows]) - x0  # x^{k+1} - x0
    spin = np.array([[row["angVel1"], row["angVel2"]] for row in rows]) * r[None, :, None]
    table[1:n + 1, :6] = pos.reshape(n, 6)
    table[1:n + 1, 6:] = np.cumsum(spin * dt, axis=0).reshape(n, 6)
    table[n + 1:] = table[n]
    loads = TabulatedMotion(prescribed=jnp.asarray(blocked), table=jnp.asarray(np.where(blocked, table, 0.0)), dt=dt)
    # The model build_model makes of this pair (one bond, made at step 0 within int_radius 1.5, no
    # late-contact candidates), without its neighbour search (seconds of compilation per pair).
    assert sc["gap"] <= SCENARIOS["int_radius"]
    material, law = _effective_material(sc["mats"]), cpm.LawOptions()
    model = dy.Model(x0=x0, radii=r, volumes=4.0 / 3.0 * np.pi * r ** 3, material=material, law=law,
                     bonds=sl.make_slots(x0, r, [0], [1]), contacts=sl.pad_slots(sl.make_slots(x0, r, [], []), 16),
                     loads=loads, dt=dt, damping=float(sc["damping"]),
                     bond_law=cpm.select_law(material, law, cpm.mix_materials(material)), rotations=True)
    v0 = np.array([s["v0"] for s in sc["spheres"]], float).reshape(-1)
    w0 = (np.array([s["w0"] for s in sc["spheres"]], float) * r[:, None]).reshape(-1)
    return sc, data, model, np.concatenate([v0, w0])


@jax.jit
def _replay(model, qdot0):
    cmap = dy.full_map(model)
    recorder = dy.make_recorder(2, [0, 1], energy=False)

    def step(state, _):
        u, v, (_, v_force, _, _) = dy.force_inputs(model, cmap, state)
        f, bonds, _, (out, _) = dy.internal_force(model, u, v, model.dt, state.bonds, state.contacts, state.n)
        new, _ = dy.leapfrog_step(model, cmap, recorder, 1, state)
        free = model.free
        first = lambda v: sl.stack3(v)[0]  # noqa: E731
        rec = dict(F=f[:6], T=f[6:] * jnp.repeat(model.radii, 3), u=u[:6],
                   u_next=jnp.where(free, new.q, model.loads.displacement((state.n + 1) * model.dt)),
                   v=jnp.where(free, new.qdot, v_force), epsN=out.eps_n[0], sigmaN=out.sigma_n[0],
                   sigmaT=first(out.sigma_t), omega=out.omega[0], kappaD=bonds.kappa[0], epsT=first(bonds.eps_t),
                   epsTPl=first(bonds.eps_t_pl), L0=bonds.l0[0], normal=first(bonds.n_prev))
        return new, rec

    state = dy.initial_state(model, cmap, qdot0=jnp.where(model.free, qdot0, 0.0))
    return jax.lax.scan(step, state, None, length=PAD - 1)[1]


def replay(name):
    sc, data, model, qdot0 = _setup(name)
    n = len(data["rows"])
    out = {k: np.asarray(v)[:n] for k, v in _replay(model, jnp.asarray(qdot0)).items()}
    x0, r = np.asarray(model.x0), np.asarray(model.radii)
    x = out["u"].reshape(n, 2, 3) + x0
    d = np.linalg.norm(x[:, 1] - x[:, 0], axis=1)
    pen = r.sum() - d
    ours = {"F1": out["F"][:, :3], "F2": out["F"][:, 3:], "T1": out["T"][:, :3], "T2": out["T"][:, 3:],
            "pos1": out["u_next"][:, :3] + x0[0], "pos2": out["u_next"][:, 3:6] + x0[1],
            "vel1": out["v"][:, :3], "vel2": out["v"][:, 3:6],
            "angVel1": out["v"][:, 6:9] / r[0], "angVel2": out["v"][:, 9:] / r[1], "pen": pen,
            "contactPoint": x[:, 0] + (r[0] - 0.5 * pen)[:, None] * out["normal"]}
    ours.update({k: out[k] for k in ("epsN", "sigmaN", "sigmaT", "omega", "kappaD", "epsT", "epsTPl", "L0", "normal")})
    return ours, data, x0


# Errors are normalised by the scenario's peak of the quantity's family (as in
# test_cpm_yade_pairs.py); positions and the contact point by the peak displacement from the start.
FAMILIES = {"F": ("F1", "F2"), "T": ("T1", "T2"), "strain": ("epsN", "epsT", "epsTPl", "kappaD"),
            "stress": ("sigmaN", "sigmaT"), "omega": ("omega",), "L0": ("L0",),
            "pos": ("pos1", "pos2", "contactPoint"), "vel": ("vel1", "vel2"), "angVel": ("angVel1", "angVel2"),
            "normal": ("normal",), "pen": ("pen",)}


@pytest.mark.parametrize("name", NAMES)
def test_rotation_pair_scenario_matches_yade(name):
    ours, data, x0 = replay(name)
    rows = data["rows"]
    ref = {key: np.array([row[key] for row in rows], float) for fam in FAMILIES.values() for key in fam}
    start = {"pos1": x0[0], "pos2": x0[1], "contactPoint": 0.5 * (x0[0] + x0[1])}
    worst = []
    for family, keys in FAMILIES.items():
        scale = max(np.max(np.abs(ref[k] - start.get(k, 0.0))) for k in keys)
        scale = scale if scale > 0 else 1.0
        for k in keys:
            err = float(np.max(np.abs(ours[k] - ref[k]))) / scale
            worst.append((err, k, scale))
            assert err <= 1e-9, f"{name} {k}: max error {err:.3e} of peak {scale:.3e}"
    print(name, "worst", max(worst))


def test_masses_and_inertia_are_yades():
    _, data, model, _ = _setup("R3_combined_damage")
    m = np.asarray(model.dof_masses())
    np.testing.assert_allclose(m[[0, 3]], data["mass"], rtol=1e-14)
    r = np.asarray(model.radii)
    np.testing.assert_allclose(m[[6, 9]] * r ** 2, data["inertia"], rtol=1e-14)


def test_with_rotations_holds_only_fully_prescribed_spheres():
    """YADE's blockedDOFs: the beam's supports and driven face ('xyzXYZ') do not rotate, uniax's end
    spheres (axial DOF only) do; the prescribed translations are unchanged."""
    from jaxdem_pod.dem import loads as ld
    motion = (ld.LoadBuilder(4).fix([0]).constant_velocity([1], (0.0, 0.2, 0.0))
              .constant_velocity([2], (0.0, 0.0, 0.1), axes=(2,)).build())
    ext = ld.with_rotations(motion)
    pres = np.asarray(ext.prescribed).reshape(2, 4, 3)
    np.testing.assert_array_equal(pres[0], np.asarray(motion.prescribed).reshape(4, 3))
    np.testing.assert_array_equal(pres[1].all(axis=1), [True, True, False, False])
    assert not pres[1, 2:].any()
    np.testing.assert_array_equal(np.asarray(ext.displacement(0.3))[:12], np.asarray(motion.displacement(0.3)))
    assert not np.any(np.asarray(ext.displacement(0.3))[12:])
