"""The beam of Applications 1 and 3 on the shared packing against YADE 2023.02a.

The fixtures come from tests/yade/beam_reference.py (rotations blocked, the drive PyRunner first;
conventions in tests/yade/README.md).

Application 1, cases (i) and (ii): YADE's row n is its state after step n: probe displacement at
t_(n+1), probe velocity v^(n+1/2), and kinetic energy 0.5 sum m |v^(n+1/2)|^2 over all 1987
spheres (fixed and driven included). Our `Recording` holds on-step quantities (the kinetic
energy of (v^(n-1/2) + v^(n+1/2)) / 2), which differ from half-step ones by O((omega dt)^2): 1.6e-3
of the peak in the first 100 steps, 0.56 % (L2) over the run. So the comparison runs the
engine's step (`dynamics.leapfrog_step`) in a scan of its own that records, after step n, the same
three quantities on YADE's convention. The runs agree to round-off over the first ~1000 steps
(undamped) and ~800 steps (damped); then damage (and in case (ii) the sign switches of the damping)
lets rounding differences grow, so later steps are compared in L2 only.

Application 3, tension: the full-order stress-strain curve of experiments/uniaxial_tension.toml,
step by step, through the peak and the fracture after it.

Tolerances are just above the values measured here (stated in the comments); runs of ours whose
load amplitude was perturbed by 1e-15 relative gave the same early-step numbers to two digits and
whole-run L2 values within the ranges stated.
"""
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem_pod
from jaxdem_pod.app import metrics
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp

FIXTURES = Path(__file__).parent / "fixtures"
N_STEPS = 6000

# Per-step agreement: (first row, end row, tolerance of probe u / max |u|, probe v / max |v|,
# kinetic energy / max KE), each tolerance just above the measured value in the comment.
EARLY = {
    "undamped": [(0, 1000, 3e-10, 1e-9, 3e-10),      # 2.0e-10, 7.6e-10, 2.0e-10
                 (1000, 1500, 1.5e-9, 1.2e-8, 2e-9)],  # 1.1e-9, 8.4e-9, 1.3e-9
    "damped": [(0, 800, 1.2e-9, 2e-8, 8e-9),         # 9.1e-10, 1.3e-8, 6.1e-9
               (800, 900, 6e-9, 5e-8, 1.2e-6)],      # 4.2e-9, 3.9e-8, 8.1e-7 (drifts apart after)
}
# Whole run, relative L2 of probe u_z and of the half-step kinetic energy.
WHOLE_RUN = {
    "undamped": (2e-3, 1.7e-3),  # 1.67e-3 (perturbed: 1.65-1.69e-3), 1.42e-3 (1.40-1.44e-3)
    "damped": (7e-3, 1e-2),      # 5.93e-3 (5.90-6.07e-3), 8.35e-3 (8.34-8.52e-3)
}


@pytest.fixture(scope="module")
def beam():
    spec = sp.load_packing("beam")
    fixed = sp.spheres_near_plane(spec, "y", -0.2, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", 0.2, 7e-3)
    probe = sp.nearest_sphere(spec, (0.0106, 0.0087, 0.0129))
    return spec, fixed, driven, probe


@jax.jit
def _yade_convention_run(model, state, probe_dofs):
    """N_STEPS engine steps; after step n: probe u(t_(n+1)), probe v^(n+1/2), kinetic energy of
    v^(n+1/2) on every DOF (prescribed ones at the velocity the step gave them, as YADE's
    kinematic bodies), the largest displacement and the live late contacts."""
    cmap = dy.full_map(model)
    recorder = dy.Recorder(probe_dofs=probe_dofs[None, :], groups=jnp.zeros((0, model.n_spheres)), energy=False)
    mass, free = model.dof_masses(), model.free

    def step(state, _):
        v_drive = dy.prescribed_motion(model, state.n * model.dt)[1]
        new, rec = dy.leapfrog_step(model, cmap, recorder, 1, state)
        v_half = jnp.where(free, new.qdot, v_drive)
        return new, dict(u=new.q[probe_dofs], v=new.qdot[probe_dofs], ke=0.5 * jnp.sum(mass * v_half * v_half),
                         u_max=jnp.max(jnp.abs(jnp.where(free, new.q, 0.0))), late=rec["damage"][2])

    return jax.lax.scan(step, state, None, length=N_STEPS)[1]


@pytest.fixture(scope="module", params=[("undamped", 0.0), ("damped", 0.3)], ids=["undamped", "damped"])
def vibration(request, beam):
    case, damping = request.param
    spec, fixed, driven, probe = beam
    ref = np.load(FIXTURES / f"yade_beam_{case}.npz")
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (0, 0, 1), 8.0e-5, 2.5e3).build()
    model, contacts = md.build_model(spec, cpm.CpmMaterial(), loads, float(ref["dt"]), damping=damping)
    out = jax.device_get(_yade_convention_run(model, dy.initial_state(model, dy.full_map(model)),
                                              jnp.arange(3) + 3 * probe))
    return case, model, contacts, ref, out


def test_beam_setup_matches_yade(beam, vibration):
    spec, fixed, driven, probe = beam
    _, model, contacts, ref, out = vibration
    assert model.bonds.size == int(ref["n_bonds"])
    assert probe == int(ref["probe_index"])
    np.testing.assert_array_equal(np.sort(fixed), np.sort(ref["fixed_index"]))
    np.testing.assert_array_equal(np.sort(driven), np.sort(ref["driven_index"]))
    # No contact forms (as in YADE), and no sphere moves far enough for simulate's contact manager
    # to rebuild the candidates: this scan is the run `simulate` makes.
    assert out["late"].max() == 0
    assert out["u_max"].max() < 0.5 * contacts.candidates.skin


def test_beam_early_steps_match_yade_step_by_step(vibration):
    case, _, _, ref, out = vibration
    ours = {"u": out["u"], "v": out["v"], "ke": out["ke"]}
    yade = {"u": ref["probe_displacement"], "v": ref["probe_velocity"], "ke": ref["kinetic_energy"]}
    for lo, hi, *tols in EARLY[case]:
        for key, tol in zip(("u", "v", "ke"), tols):
            diff = np.abs(ours[key][lo:hi] - yade[key][lo:hi]).reshape(hi - lo, -1).max(axis=1)
            err = diff / np.abs(yade[key]).max()
            worst = int(np.argmax(err))
            assert err[worst] <= tol, (f"{case}: {key} differs from YADE by {err[worst]:.3e} of its maximum after "
                                       f"step {lo + worst} (steps {lo}-{hi - 1}, tolerance {tol:.1e})")


def test_beam_whole_run_matches_yade(vibration):
    case, _, _, ref, out = vibration
    tol_u, tol_ke = WHOLE_RUN[case]
    err_u = metrics.relative_l2(out["u"][:, 2], ref["probe_displacement"][:, 2])
    err_ke = metrics.relative_l2(out["ke"], ref["kinetic_energy"])
    assert err_u <= tol_u, f"{case}: probe z displacement differs from YADE by {err_u:.3e} (L2)"
    assert err_ke <= tol_ke, f"{case}: half-step kinetic energy differs from YADE by {err_ke:.3e} (L2)"


# --- Application 3, tension -------------------------------------------------------------------

TENSION_STEPS = 3300
END_SPEED = 0.15 * 0.4  # m/s: strain rate 0.15 1/s times the length
LENGTH, RADIUS = 0.4, 0.02241  # m: strain = end displacement / LENGTH, stress = force / (pi RADIUS^2)


@pytest.fixture(scope="module")
def tension(beam):
    """experiments/uniaxial_tension.toml's full-order run: stress (tension positive, Pa) and strain
    of step n pair the force on the driven spheres computed from u(t_n) with the end displacement
    u_p(t_n), as app/uniaxial.py and the fixture do."""
    spec, fixed, driven, probe = beam
    ref = np.load(Path(jaxdem_pod.__file__).parent / "data" / "yade_beam_tension.npz")
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).constant_velocity(driven, (0.0, END_SPEED, 0.0)).build()
    model, contacts = md.build_model(spec, cpm.CpmMaterial(), loads, float(ref["dt"]))
    cmap = dy.full_map(model)
    rec = dy.make_recorder(spec.n_spheres, [probe], [driven], field_stride=100, energy=False)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), TENSION_STEPS, rec, chunk=1100,
                          contact_manager=contacts)
    stress = -r.group_force[:, 0, 1] / (np.pi * RADIUS ** 2)
    strain = END_SPEED * r.time / LENGTH
    return ref, r, stress, strain


def test_beam_tension_curve_matches_yade_step_by_step(tension):
    """Every step, before and after the peak: the two runs agree to 7.0e-11 (before) and 4.2e-10
    (after, through the fracture) of the peak stress; the strains are the same end motion
    (YADE's from positions: 6.4e-10 relative)."""
    ref, r, stress, strain = tension
    assert ref["stress"].shape == stress.shape == (TENSION_STEPS,)
    y_stress, y_strain = -ref["stress"], ref["strain"]
    np.testing.assert_allclose(strain, y_strain, rtol=1e-9, atol=1e-15)
    peak = y_stress.max()
    i_peak = int(np.argmax(y_stress))
    err = np.abs(stress - y_stress) / peak
    assert err[: i_peak + 1].max() <= 1e-10, f"pre-peak: {err[: i_peak + 1].max():.2e} of the peak"
    assert err[i_peak + 1:].max() <= 6e-10, f"post-peak: {err[i_peak + 1:].max():.2e} of the peak"
    # The bonds near the driven end crack: the curve falls to 56 % of the peak by the end (YADE 2.35 MPa).
    assert stress[-1] < 0.6 * peak and r.damage[-1, 1] > 0.99
    # Probe P (YADE's row n is after step n): 2.8e-11 of its largest displacement.
    p_yade = ref["probe_displacement"][:-1]
    assert np.abs(r.probe_displacement[1:, 0] - p_yade).max() <= 6e-11 * np.abs(p_yade).max()


def test_beam_tension_peak_and_curve_l2_match_yade(tension):
    """Peak 4.20016 MPa at strain 2.78750e-4 (step 2463) in both: stress 1.3e-11 apart; curve L2
    (metrics.curve_l2_error, the report's yade_check) 7.7e-11."""
    ref, _, stress, strain = tension
    y_stress, y_strain = -ref["stress"], ref["strain"]
    i_yade, i_ours = int(np.argmax(y_stress)), int(np.argmax(stress))
    assert i_ours == i_yade
    assert abs(stress[i_ours] / y_stress[i_yade] - 1) <= 5e-11
    assert abs(strain[i_ours] / y_strain[i_yade] - 1) <= 1e-9
    assert stress[i_ours] == pytest.approx(4.20016e6, rel=2e-6)
    assert metrics.curve_l2_error(strain, stress, y_strain, y_stress) <= 1.5e-10
