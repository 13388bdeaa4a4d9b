# YADE reference runs for the cantilevered CPM beam (experiments: Application 1 and 3).
#
# Run headless with YADE 2023.02a, from the repository root:
#     yade -n -j1 -x tests/yade/beam_reference.py CASE [--out FILE] [--drive first|beforeNewton]
# CASE is one of
#     undamped  Application 1, case (i):  sinusoidal drive, damping 0     -> yade_beam_undamped.npz
#     damped    Application 1, case (ii): sinusoidal drive, damping 0.3   -> yade_beam_damped.npz
#     tension   Application 3, tension:   end pulled at 0.15/s * 0.4 m    -> yade_beam_tension.npz
#     compression_rot  Application 3 with rotations free, compression: end pushed at 0.5/s * 0.4 m,
#               4000 steps                                             -> yade_beam_compression_rot.npz
#     tension_rot      Application 3 with rotations free, tension (as `tension`, rotations free)
#                                                                      -> yade_beam_tension_rot.npz
#     timing    wall time per step of case (i) with no Python engine in the loop (prints only)
# The case can also be given as the environment variable BEAM_CASE.
# --drive says where the driven spheres' velocity for step n is written (see the engine list):
#     first         (default, used for the fixtures) before the InteractionLoop of step n;
#     beforeNewton  between the InteractionLoop and NewtonIntegrator of step n.
# Both put the driven spheres at exactly x0 + u(t_{n+1}) after step n; they differ only in the
# velocity that Ig2_Sphere_Sphere_ScGeom uses for the shear increment of bonds to driven spheres.
# yade passes everything after the script name on to sys.argv.
#
# The cases without `_rot` are translation-only: every body has its rotations blocked ('XYZ'), so
# YADE runs the same 3-DOF model as the JAX port. The `_rot` cases run YADE's default: the free
# spheres have all 6 DOFs free (docs/rotations.md); the prescribed spheres (both ends) have
# translations AND rotations prescribed ('xyzXYZ', angular velocity 0).
# Diagnostics (docs/rotations.md, the kinetic-energy blow-up of compression_rot):
#     --steps N        run N steps instead of the case's default; no fixture is written unless --out
#     --diag FILE      also write FILE (npz): every 10th step each sphere's translational and
#                      rotational kinetic energy, every step the state of the --watch spheres, and
#                      at the end each sphere's contacts
#     --watch I,J,...  CSV indices of the spheres whose state --diag records every step

import math
import os
import sys
import time

import numpy as np
from yade import *  # noqa: F401,F403  (O, engines, functors, utils, Vector3)
from yade import utils
import yade.config

HERE = os.path.dirname(os.path.abspath(sys.argv[0]))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
PACKING = os.path.join(REPO, "jaxdem_pod", "data", "beam.csv")
FIXTURES = os.path.join(REPO, "tests", "fixtures")
# The tension reference ships with the package: the uniaxial report compares with it.
PACKAGE_DATA = os.path.join(REPO, "jaxdem_pod", "data")

# ---------------------------------------------------------------------------------------------
# Setup constants (experiments.md, Application 1 and 3; all SI)
# ---------------------------------------------------------------------------------------------
YOUNG, POISSON, SIGMA_T = 24e9, 0.2, 3.5e6
FRICTION_ANGLE = math.atan(0.8)
EPS_CRACK_ONSET, REL_DUCTILITY, DENSITY = 1e-4, 30.0, 4800.0
INT_RADIUS = 1.5  # pairs with d <= 1.5 (r1 + r2) at step 0 become cohesive bonds
DT = 7.545e-7
Y_END = 0.2  # beam faces at y = -0.2 and y = +0.2
END_TOL = 7e-3  # one sphere diameter
PROBE_TARGET = np.array([0.0106, 0.0087, 0.0129])
AMPLITUDE, FREQUENCY = 8.0e-5, 2.5e3  # sinusoidal drive (Application 1)
N_STEPS_BEAM = 6000
TENSION_RATE, BEAM_LENGTH, BEAM_RADIUS = 0.15, 0.4, 0.02241
N_STEPS_TENSION = 3300
COMPRESSION_RATE, N_STEPS_COMPRESSION = 0.5, 4000  # experiments/uniaxial_compression.toml, 4000 steps (issue #18)
CROSS_SECTION = math.pi * BEAM_RADIUS**2

CASES = {
    "undamped": dict(damping=0.0, load="sine", steps=N_STEPS_BEAM, out="yade_beam_undamped.npz"),
    "damped": dict(damping=0.3, load="sine", steps=N_STEPS_BEAM, out="yade_beam_damped.npz"),
    "tension": dict(damping=0.0, load="tension", steps=N_STEPS_TENSION, out="yade_beam_tension.npz"),
    "timing": dict(damping=0.0, load="harmonic", steps=2000, out=None),
    "compression_rot": dict(damping=0.0, load="compression", steps=N_STEPS_COMPRESSION,
                            out="yade_beam_compression_rot.npz", rotations=True),
    "tension_rot": dict(damping=0.0, load="tension", steps=N_STEPS_TENSION, out="yade_beam_tension_rot.npz",
                        rotations=True),
}
UNIAXIAL = ("tension", "compression")


def parse_args(argv):
    case = os.environ.get("BEAM_CASE")
    out, drive_at, steps, diag, watch = None, "first", None, None, []
    args = list(argv[1:])
    while args:
        a = args.pop(0)
        if a == "--out":
            out = args.pop(0)
        elif a == "--steps":
            steps = int(args.pop(0))
        elif a == "--diag":
            diag = args.pop(0)
        elif a == "--watch":
            watch = [int(i) for i in args.pop(0).split(",") if i]
        elif a == "--drive":
            drive_at = args.pop(0)
        else:
            case = a
    if case not in CASES:
        raise SystemExit("usage: yade -n -x beam_reference.py {%s} [--out FILE] [--drive first|beforeNewton] "
                         "[--steps N] [--diag FILE] [--watch I,J,...]"
                         % "|".join(CASES))
    if drive_at not in ("first", "beforeNewton"):
        raise SystemExit("--drive must be 'first' or 'beforeNewton'")
    return case, out, drive_at, steps, diag, watch


CASE, OUT, DRIVE_AT, STEPS, DIAG, WATCH = parse_args(sys.argv)
CFG = dict(CASES[CASE])
if STEPS is not None:
    CFG["steps"] = STEPS
ROTATIONS = CFG.get("rotations", False)

# ---------------------------------------------------------------------------------------------
# Specimen
# ---------------------------------------------------------------------------------------------
data = np.loadtxt(PACKING, delimiter=",", skiprows=1)
X0, RAD = data[:, :3].copy(), data[:, 3].copy()
N = len(X0)

mat = O.materials.append(CpmMat(young=YOUNG, poisson=POISSON, sigmaT=SIGMA_T, frictionAngle=FRICTION_ANGLE,
                                epsCrackOnset=EPS_CRACK_ONSET, relDuctility=REL_DUCTILITY, density=DENSITY))
ids = [O.bodies.append(utils.sphere(tuple(c), float(r), material=mat)) for c, r in zip(X0, RAD)]
# Body ids must equal CSV row indices: the fixtures index spheres in CSV order.
assert ids == list(range(N))
for b in O.bodies:
    # translation-only cases: no rotations anywhere; _rot cases: everything free (YADE's default)
    b.state.blockedDOFs = "" if ROTATIONS else "XYZ"

fixed = np.nonzero(np.abs(X0[:, 1] + Y_END) <= END_TOL)[0]
driven = np.nonzero(np.abs(X0[:, 1] - Y_END) <= END_TOL)[0]
for i in np.concatenate([fixed, driven]):
    # All translations prescribed; NewtonIntegrator then leaves vel untouched and only does
    # pos += dt * vel, which is how the prescribed motion is imposed.
    O.bodies[int(i)].state.blockedDOFs = "xyzXYZ"
    O.bodies[int(i)].state.vel = Vector3(0, 0, 0)
    O.bodies[int(i)].state.angVel = Vector3(0, 0, 0)  # prescribed: no spin

probe = int(np.argmin(np.linalg.norm(X0 - PROBE_TARGET, axis=1)))
assert probe not in set(fixed) | set(driven)
MASS = np.array([b.state.mass for b in O.bodies])
assert np.allclose(MASS, DENSITY * 4.0 / 3.0 * math.pi * RAD**3, rtol=1e-12)

driven_ids = [int(i) for i in driven]
driven_x0 = [Vector3(*X0[i]) for i in driven_ids]


def count_pairs_numpy():
    """Pairs with centre distance <= INT_RADIUS (r1 + r2), brute force (N is small)."""
    d2 = ((X0[:, None, :] - X0[None, :, :]) ** 2).sum(-1)
    lim2 = (INT_RADIUS * (RAD[:, None] + RAD[None, :])) ** 2
    iu = np.triu_indices(N, 1)
    d2, lim2 = d2[iu], lim2[iu]
    near = np.sum(np.abs(np.sqrt(d2) / np.sqrt(lim2) - 1.0) < 1e-9)  # pairs on the threshold
    return int(np.sum(d2 <= lim2)), int(near)


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------
def end_displacement(t):
    """Prescribed displacement u(t) of the driven end (rigid, all three components)."""
    if CFG["load"] == "tension":
        return Vector3(0.0, TENSION_RATE * BEAM_LENGTH * t, 0.0)
    if CFG["load"] == "compression":
        return Vector3(0.0, -COMPRESSION_RATE * BEAM_LENGTH * t, 0.0)
    return Vector3(0.0, 0.0, AMPLITUDE * math.sin(2.0 * math.pi * FREQUENCY * t))


def drive():
    # Runs during step n (O.iter == n), before NewtonIntegrator. Newton does pos += dt * vel for
    # the blocked driven spheres, so this velocity puts them at exactly x0 + u(t_{n+1}) after the
    # step (up to one rounding). The time comes from the step counter, not from the accumulated
    # O.time, so it carries no round-off drift.
    u_next = end_displacement((O.iter + 1) * DT)
    for i, x0 in zip(driven_ids, driven_x0):
        st = O.bodies[i].state
        st.vel = (x0 + u_next - st.pos) / DT


# ---------------------------------------------------------------------------------------------
# Recording (after NewtonIntegrator: positions x^{n+1}, velocities v^{n+1/2})
# ---------------------------------------------------------------------------------------------
NS = CFG["steps"]
rec_disp = np.zeros((NS, 3))
rec_vel = np.zeros((NS, 3))
rec_ke = np.zeros(NS)
rec_fy = np.zeros(NS)  # tension/compression only: y force on the moving spheres in step n (from x^n)
rec_end_disp = np.zeros(NS)  # tension/compression only: mean y displacement of the moving spheres, x^{n+1}
rec_ke_rot = np.zeros(NS)  # _rot cases: 0.5 sum I |w^{n+1/2}|^2 (spheres: I = 2/5 m r^2, isotropic)
rec_angvel = np.zeros((NS, 3))  # _rot cases: probe angular velocity w^{n+1/2}
INERTIA = np.array([b.state.inertia[0] for b in O.bodies])
DIAG_STRIDE = 10
if DIAG:
    diag_ke_t = np.zeros((NS // DIAG_STRIDE + 1, N), np.float32)
    diag_ke_r = np.zeros((NS // DIAG_STRIDE + 1, N), np.float32)
    diag_watch = {k: np.zeros((NS, len(WATCH), 3)) for k in ("pos", "vel", "angVel", "force", "torque")}
    diag_ncontacts = np.zeros((NS, len(WATCH)), np.int32)
probe_x0 = Vector3(*X0[probe])
bodies_list = list(O.bodies)


def record():
    n = O.iter
    st = O.bodies[probe].state
    rec_disp[n] = tuple(st.pos - probe_x0)
    rec_vel[n] = tuple(st.vel)
    # utils.kineticEnergy() skips non-dynamic bodies (all DOFs blocked), but the fixtures want
    # the kinetic energy of ALL spheres, driven ones included, so sum it here.
    rec_ke[n] = 0.5 * sum(b.state.mass * b.state.vel.squaredNorm() for b in bodies_list)
    if DIAG:
        if n % DIAG_STRIDE == 0:
            diag_ke_t[n // DIAG_STRIDE] = [0.5 * b.state.mass * b.state.vel.squaredNorm() for b in bodies_list]
            diag_ke_r[n // DIAG_STRIDE] = [0.5 * b.state.inertia[0] * b.state.angVel.squaredNorm() for b in bodies_list]
        for w, i in enumerate(WATCH):
            sw = O.bodies[i].state
            for key, val in (("pos", sw.pos), ("vel", sw.vel), ("angVel", sw.angVel), ("force", O.forces.f(i)),
                             ("torque", O.forces.t(i))):
                diag_watch[key][n, w] = tuple(val)
            diag_ncontacts[n, w] = sum(1 for I in O.bodies[i].intrs() if I.isReal)
    if ROTATIONS:
        rec_angvel[n] = tuple(st.angVel)
        rec_ke_rot[n] = 0.5 * sum(b.state.inertia[0] * b.state.angVel.squaredNorm() for b in bodies_list)
    if CFG["load"] in UNIAXIAL:
        # O.forces still holds this step's forces, computed by the InteractionLoop from x^n.
        rec_fy[n] = sum(O.forces.f(i)[1] for i in driven_ids)
        rec_end_disp[n] = sum(O.bodies[i].state.pos[1] for i in driven_ids) / len(driven_ids) \
            - float(np.mean(X0[driven, 1]))


# ---------------------------------------------------------------------------------------------
# Engines
# ---------------------------------------------------------------------------------------------
bo1 = Bo1_Sphere_Aabb(aabbEnlargeFactor=INT_RADIUS)
ig2 = Ig2_Sphere_Sphere_ScGeom(interactionDetectionFactor=INT_RADIUS)
core = [
    ForceResetter(),
    InsertionSortCollider([bo1]),
    InteractionLoop([ig2], [Ip2_CpmMat_CpmMat_CpmPhys()], [Law2_ScGeom_CpmPhys_Cpm()]),
]
newton = NewtonIntegrator(damping=CFG["damping"])
# initRun=True: PeriodicEngine would otherwise skip iteration 0.
drive_runner = PyRunner(command="drive()", iterPeriod=1, initRun=True, label="driveRunner")
record_runner = PyRunner(command="record()", iterPeriod=1, initRun=True, label="recordRunner")

if CFG["load"] in ("sine",) + UNIAXIAL:
    # The uniaxial end also goes through drive() (velocity ~ constant, +0.06 or -0.2 m/s): this keeps its
    # position exact instead of accumulating pos += dt v round-off, and lets --drive apply to it.
    if DRIVE_AT == "first":
        # As asked: the velocity for step n is written before the InteractionLoop of step n.
        # Ig2_Sphere_Sphere_ScGeom takes the shear increment from the velocities it finds there,
        # so in step n the bonds to driven spheres see (x^{n+1} - x^n)/dt (one step ahead).
        O.engines = [drive_runner] + core + [newton, record_runner]
    else:
        # Alternative: in step n the shear increment sees (x^n - x^{n-1})/dt for driven spheres,
        # the "velocity that moved it here", as for free spheres (cpm-law.md section 3).
        O.engines = core + [drive_runner, newton, record_runner]
else:
    # timing: the built-in harmonic motion keeps Python out of the loop. HarmonicMotionEngine sets
    # v = -A w sin(w t + fi); fi = -pi/2 gives u = A sin(w t), the same load (the velocity is the
    # analytic one, not the exact-position one, which is irrelevant for timing).
    O.engines = core + [HarmonicMotionEngine(A=(0, 0, AMPLITUDE), f=(0, 0, FREQUENCY),
                                             fi=(0, 0, -math.pi / 2), ids=driven_ids), newton]
O.dt = DT

print("CASE %s  drive=%s  damping=%g  steps=%d  threads=%s" % (CASE, DRIVE_AT, CFG["damping"], NS,
                                                               os.environ.get("OMP_NUM_THREADS", "?")))
print("spheres %d  fixed %d  driven %d  probe %d at %s (target %s)" % (N, len(fixed), len(driven), probe,
                                                                       X0[probe], PROBE_TARGET))

# Step 0 with the enlarged detection range creates the bonds; then back to 1 (as uniax.py does)
# so that later contacts need real overlap.
t0 = time.perf_counter()
O.run(1, True)
bo1.aabbEnlargeFactor = ig2.interactionDetectionFactor = 1.0
n_bonds = sum(1 for I in O.interactions if I.isReal)
n_cohesive = sum(1 for I in O.interactions if I.isReal and I.phys.isCohesive)
n_pairs, n_on_threshold = count_pairs_numpy()
print("bonds after step 0: yade %d (cohesive %d)  numpy d <= %.1f(r1+r2): %d  (pairs within 1e-9 of threshold: %d)"
      % (n_bonds, n_cohesive, INT_RADIUS, n_pairs, n_on_threshold))
assert n_bonds == n_pairs == n_cohesive

t1, c1 = time.perf_counter(), time.process_time()
O.run(NS - 1, True)
t2, c2 = time.perf_counter(), time.process_time()
assert O.iter == NS
ms_per_step = (t2 - t1) / (NS - 1) * 1e3
print("wall time: step 0 %.3f s, steps 1..%d %.3f s = %.4f ms/step = %.2f ns per bond-step"
      % (t1 - t0, NS - 1, t2 - t1, ms_per_step, ms_per_step * 1e6 / n_bonds))
# CPU time of all threads: with -j1 on a busy machine it is a steadier figure than the wall time.
print("cpu time: steps 1..%d %.3f s = %.4f ms/step (all threads)" % (NS - 1, c2 - c1, (c2 - c1) / (NS - 1) * 1e3))

n_real_end = sum(1 for I in O.interactions if I.isReal)
n_coh_end = sum(1 for I in O.interactions if I.isReal and I.phys.isCohesive)
max_omega = max(I.phys.omega for I in O.interactions if I.isReal and I.phys.isCohesive)
n_damaged = sum(1 for I in O.interactions if I.isReal and I.phys.isCohesive and I.phys.omega > 0)
print("interactions at end: real %d, cohesive %d, damaged bonds %d, max omega %.4g"
      % (n_real_end, n_coh_end, n_damaged, max_omega))

if CASE == "timing":
    sys.exit(0)

# Check that the prescribed spheres sit where they should after the last step (t_NS).
pos_end = np.array([tuple(O.bodies[i].state.pos) for i in range(N)])
target = X0[driven] + np.array(tuple(end_displacement(NS * DT)))
drive_err = float(np.abs(pos_end[driven] - target).max())
fixed_err = float(np.abs(pos_end[fixed] - X0[fixed]).max())
print("max position error after step %d: driven %.3e m, fixed %.3e m" % (NS - 1, drive_err, fixed_err))

version = "YADE %s (Debian package), OMP threads %s" % (yade.config.version, os.environ.get("OMP_NUM_THREADS", "?"))
command = "yade -n -j%s -x tests/yade/beam_reference.py %s --drive %s" % (
    os.environ.get("OMP_NUM_THREADS", "1"), CASE, DRIVE_AT)
DRIVE_WHERE = (
    "first in the engine list (before the InteractionLoop, so the shear increment of step n sees "
    "(x^{n+1} - x^n)/dt for driven spheres)" if DRIVE_AT == "first" else
    "between the InteractionLoop and NewtonIntegrator (the shear increment of step n sees "
    "(x^n - x^{n-1})/dt for driven spheres)")
common = dict(probe_index=np.int64(probe), n_bonds=np.int64(n_bonds), dt=np.float64(DT),
              fixed_index=fixed.astype(np.int64), driven_index=driven.astype(np.int64))

if CFG["load"] == "sine":
    meta = (
        "Application 1 (cantilevered beam), case %s: NewtonIntegrator damping %g, %d steps, dt %.4e s. "
        "Row n (0-based) is YADE's state after step n: probe_displacement = pos - pos0 at t_{n+1} = (n+1) dt; "
        "probe_velocity = the leapfrog velocity v^{n+1/2} that moved the sphere from t_n to t_{n+1}; "
        "kinetic_energy = 0.5 sum m |v^{n+1/2}|^2 over all %d spheres (fixed and driven included). "
        "Driven spheres (|y - 0.2| <= 7e-3) have all DOFs blocked; a PyRunner placed %s sets their velocity "
        "to (x0 + u(t_{n+1}) - pos)/dt in step n, u = (0, 0, %g sin(2 pi %g t)); max driven position error "
        "at the end %.2e m. Fixed spheres (|y + 0.2| <= 7e-3): all DOFs blocked, v = 0. Rotations blocked on "
        "every body. Bonds: all pairs with d <= 1.5 (r1 + r2) at step 0 (%d), factors reset to 1 after step 0. "
        "%s. Command: %s"
        % (CASE, CFG["damping"], NS, DT, N, DRIVE_WHERE, AMPLITUDE, FREQUENCY, drive_err, n_bonds, version, command))
    arrays = dict(probe_displacement=rec_disp, probe_velocity=rec_vel, kinetic_energy=rec_ke)
else:
    stress = rec_fy / CROSS_SECTION
    # Strain at the positions the force was computed from (x^n): the end has moved n v dt.
    strain = np.concatenate([[0.0], rec_end_disp[:-1]]) / BEAM_LENGTH
    meta = (
        "Application 3, tension: the spheres with |y - 0.2| <= 7e-3 move rigidly with v = (0, %g, 0) m/s "
        "(all DOFs blocked; a PyRunner placed %s sets vel = (x0 + u(t_{n+1}) - pos)/dt in step n), fixed end as in Application 1, damping 0, "
        "%d steps, dt %.4e s. stress[n] = sum over the moving spheres of O.forces.f(id)[1] in step n, divided "
        "by pi 0.02241^2 (raw sign: NEGATIVE in tension, the specimen pulls the end back; force_y is the same "
        "sum in N). It is the force of step n, computed by the InteractionLoop from positions x^n, i.e. before "
        "that step's Newton update. strain[n] = end displacement at x^n / 0.4 = n v dt / 0.4 (from positions), "
        "aligned with stress. probe_displacement[n] = pos - pos0 after step n (t_{n+1}), like the Application 1 "
        "fixtures. Max moving-end position error at the end %.2e m. Bonds at step 0: %d. %s. Command: %s"
        % (TENSION_RATE * BEAM_LENGTH, DRIVE_WHERE, NS, DT, drive_err, n_bonds, version, command))
    arrays = dict(stress=stress, strain=strain, force_y=rec_fy, probe_displacement=rec_disp)
    if ROTATIONS:
        rate = (TENSION_RATE if CFG["load"] == "tension" else -COMPRESSION_RATE) * BEAM_LENGTH
        meta = (
            "Application 3 with rotations free, %s: the spheres with |y - 0.2| <= 7e-3 move rigidly with "
            "v = (0, %g, 0) m/s and no spin (blockedDOFs 'xyzXYZ', angVel 0; a PyRunner placed %s sets vel = "
            "(x0 + u(t_{n+1}) - pos)/dt in step n); the spheres with |y + 0.2| <= 7e-3 are fixed ('xyzXYZ', v = 0, "
            "angVel 0); every other sphere has all 6 DOFs free (YADE's default; inertia 2/5 m r^2). Damping 0, "
            "%d steps, dt %.4e s. stress[n] = sum over the moving spheres of O.forces.f(id)[1] in step n divided "
            "by pi 0.02241^2, raw sign (NEGATIVE in tension, POSITIVE in compression: the specimen pushes the end "
            "back); force_y the same sum in N; from positions x^n, before that step's Newton update. strain[n] = "
            "end displacement at x^n / 0.4 = n v dt / 0.4, aligned with stress (negative in compression). "
            "probe_displacement[n] = pos - pos0 of the probe after step n (t_{n+1}); probe_angular_velocity[n] its "
            "w^{n+1/2}; kinetic_energy[n] = 0.5 sum m |v^{n+1/2}|^2 and rotational_kinetic_energy[n] = "
            "0.5 sum I |w^{n+1/2}|^2 over all %d spheres (prescribed ones included). Max moving-end position error "
            "at the end %.2e m. Bonds at step 0: %d. %s. Command: %s"
            % (CFG["load"], rate, DRIVE_WHERE, NS, DT, N, drive_err, n_bonds, version, command))
        arrays.update(kinetic_energy=rec_ke, rotational_kinetic_energy=rec_ke_rot, probe_angular_velocity=rec_angvel)

if DIAG:
    contacts_end = np.zeros(N, np.int64)
    bonds_end = np.zeros(N, np.int64)
    omega_sum = np.zeros(N)
    for I in O.interactions:
        if not I.isReal:
            continue
        for i in (I.id1, I.id2):
            contacts_end[i] += 1
            if I.phys.isCohesive:
                bonds_end[i] += 1
                omega_sum[i] += I.phys.omega
    np.savez_compressed(DIAG, steps=np.arange(0, NS, DIAG_STRIDE), ke_trans=diag_ke_t[:len(range(0, NS, DIAG_STRIDE))],
                        ke_rot=diag_ke_r[:len(range(0, NS, DIAG_STRIDE))], watch=np.array(WATCH, np.int64),
                        watch_ncontacts=diag_ncontacts, contacts_end=contacts_end, bonds_end=bonds_end,
                        mean_omega_end=omega_sum / np.maximum(bonds_end, 1), mass=MASS, inertia=INERTIA,
                        stress=rec_fy / CROSS_SECTION, ke_total_trans=rec_ke, ke_total_rot=rec_ke_rot,
                        **{"watch_" + k: v for k, v in diag_watch.items()})
    print("wrote diagnostics %s" % DIAG)

if STEPS is not None and OUT is None:
    print("--steps without --out: no fixture written")
    sys.exit(0)
out = OUT or os.path.join(PACKAGE_DATA if CASE == "tension" else FIXTURES, CFG["out"])
os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
np.savez_compressed(out, meta=np.array(meta), **arrays, **common)
print("wrote %s (%d bytes)" % (out, os.path.getsize(out)))
print("peak |u_z| of probe %.6e m at step %d; final KE %.6e J"
      % (np.abs(rec_disp[:, 2]).max(), int(np.abs(rec_disp[:, 2]).argmax()), rec_ke[-1]))
