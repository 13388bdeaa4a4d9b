# Two-sphere CPM scenarios with rotations free (YADE's default), for docs/rotations.md and issue #18.
#
# Run headless with YADE 2023.02a, from the repository root:
#     yade -n -j1 -x tests/yade/pairs_rotation.py [NAME ...] [--out DIR]
# Without names every scenario runs. Output (DIR defaults to tests/fixtures/yade_pairs_rot/):
#     scenarios.json.gz   the inputs of every scenario (what a replay needs, SI units)
#     NAME.json.gz        YADE's state after every step k
# The row layout extends the translation-only fixtures (tests/fixtures/yade_pairs/T*.json.gz):
# the same contact keys, plus the force and torque on both spheres and both spheres' kinematics.
#
# Conventions shared with tests/yade/beam_reference.py and the translation-only pairs:
# - the drive PyRunner is the FIRST engine, so the prescribed velocity of step k is what
#   Ig2_Sphere_Sphere_ScGeom sees in step k (prescribed DOFs run one step ahead of free ones);
# - step 0 runs with aabbEnlargeFactor = interactionDetectionFactor = 1.5 (all pairs here are
#   bonded in step 0, cohesive), both factors are set back to 1 after it;
# - -j1, so that the force sums are deterministic.
# A sphere's prescribed DOFs are those named in its blockedDOFs ('xyzXYZ' letters); NewtonIntegrator
# leaves their velocity alone, the drive writes it every step. Free DOFs are integrated by Newton.

import gzip
import json
import math
import os
import sys

from yade import *  # noqa: F401,F403  (O, engines, functors, Vector3, Quaternion)
from yade import utils
import yade.config

HERE = os.path.dirname(os.path.abspath(sys.argv[0]))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
OUT_DIR = os.path.join(REPO, "tests", "fixtures", "yade_pairs_rot")

DT = 1e-7
INT_RADIUS = 1.5

# Materials as in the translation-only pairs: M_A is uniax.py's concrete, M_B a different one so
# that mixing (and unequal radii) also run with rotations.
M_A = dict(young=24e9, poisson=0.2, sigmaT=3.5e6, frictionAngle=math.atan(0.8), epsCrackOnset=1e-4,
           relDuctility=30, density=4800)
M_B = dict(young=30e9, poisson=0.3, sigmaT=2.5e6, frictionAngle=0.6, epsCrackOnset=1.2e-4,
           relDuctility=20, density=4800)


# Angular velocity that turns the pair by pi/2 in 262 steps (6.0e-3 rad per step).
QUARTER_TURN = 0.5 * math.pi / (262 * DT)


def seg(steps, s1=None, s2=None, orbit=None):
    """A run of `steps` steps with constant prescribed motion.

    s1, s2: per sphere {"dx": displacement of its prescribed translations per step, in units of the
    initial centre distance d0 (so velocity = dx d0 / dt), "w": angular velocity of its prescribed
    rotations (rad/s)}; DOFs left out are held at zero velocity.
    orbit: {"omega": rad/s vector, "spin": bool}: both spheres' prescribed translations follow the
    exact rigid rotation of the pair about its midpoint (the velocity is set to reach the exact
    circle position at the end of the step); with spin, their prescribed rotations get omega too.
    """
    d = {"steps": steps}
    if orbit is not None:
        d["orbit"] = orbit
    else:
        d["spheres"] = [s1 or {}, s2 or {}]
    return d


def sphere(blocked, v0=(0, 0, 0), w0=(0, 0, 0)):
    """blocked: YADE blockedDOFs string; v0, w0: initial velocity (m/s) and angular velocity (rad/s)."""
    return {"blocked": blocked, "v0": list(v0), "w0": list(w0)}


# Every scenario: radii r (m), initial centre distance gap (r1 + r2) along the unit vector
# `direction` from sphere 1 (at the origin) to sphere 2, materials, Law2 options, NewtonIntegrator
# damping, the two spheres' DOFs and initial velocities, and the path.
SCENARIOS = {
    # Shear produces spin: sphere 2 is pushed tangentially (+y) while sphere 1, held in place,
    # may rotate. Its spin feeds back into the shear increment (rolling), so the bond is sheared
    # less than the imposed displacement says; the sphere oscillates about z.
    "R1_shear_spin": dict(
        r=[1e-3, 1e-3], gap=1.0, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.0,
        spheres=[sphere("xyz"), sphere("xyzXYZ")],
        path=[seg(1), seg(150, s2={"dx": [0, 1e-5, 0]}), seg(50), seg(100, s2={"dx": [0, -1e-5, 0]})]),
    # Prescribed spins of sphere 2 (sphere 1 fixed): rolling about a tangent axis (z) shears the
    # bond by r2 w dt per step; twist about the normal (x) rotates the stored shear strain about
    # the normal (half of the spin enters, the mean of both spheres); an oblique spin does both;
    # counter-rotation r1 w1 = -r2 w2 (both spheres spinning, rolling without slip) adds no shear;
    # finally rolling on into plastic sliding.
    "R2_prescribed_spin": dict(
        r=[1e-3, 1e-3], gap=1.0, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.0,
        spheres=[sphere("xyzXYZ"), sphere("xyzXYZ")],
        path=[seg(1),
              seg(50, s2={"w": [0, 0, 200.0]}),           # roll: 1e-5 d0 of shear per step
              seg(100, s2={"w": [3.1416e5, 0, 0]}),       # twist: ~pi/2 of rotation of epsT about n
              seg(60, s2={"w": [-1e5, 120.0, -150.0]}),   # oblique
              seg(40, s1={"w": [0, 300.0, 200.0]}, s2={"w": [0, -300.0, -200.0]}),  # rolling, no slip
              seg(100, s2={"w": [0, 0, 400.0]})]),        # roll into sliding
    # Combined normal, tangential and spin motion with damage, on a distant bond between unequal
    # spheres of different materials, along an oblique axis: sphere 2 is kinematic (translating and
    # spinning), sphere 1 is held in place and free to rotate about x and z (its y rotation is
    # blocked: a partly blocked rotation).
    "R3_combined_damage": dict(
        r=[1e-3, 1.5e-3], gap=1.2, direction=[0.6, 0.48, 0.64], mats=[M_A, M_B], law={}, damping=0.0,
        spheres=[sphere("xyzY"), sphere("xyzXYZ")],
        path=[seg(1),
              seg(60, s2={"dx": [3e-6, 1e-6, 3e-6], "w": [0, 150.0, -100.0]}),   # pull (into damage) + shear + spin
              seg(40, s2={"dx": [2e-6, -2e-6, 1e-6], "w": [200.0, 0, 100.0]}),
              seg(80, s2={"dx": [-6e-6, -3e-6, -4e-6], "w": [-100.0, 50.0, 0]}),  # back into compression
              seg(120, s2={"dx": [0, 8e-6, -6e-6], "w": [0, -200.0, 300.0]})]),  # shear under compression
    # A free sphere (all 6 DOFs dynamic) bonded to a kinematic one that translates and spins;
    # sphere 2 also starts moving. Damping 0 and 0.3: the translational and rotational leapfrog
    # and local damping of a dynamic sphere.
    "R4a_free_sphere_undamped": dict(
        r=[1e-3, 1e-3], gap=1.05, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.0,
        spheres=[sphere("xyzXYZ"), sphere("", v0=(0.3, -0.02, 0.015), w0=(30.0, -20.0, 50.0))],
        path=[seg(40, s1={"dx": [0, 4e-6, -2e-6], "w": [0, 0, 300.0]}),
              seg(40, s1={"dx": [-3e-6, 0, 0], "w": [400.0, -200.0, 0]}),
              seg(220)]),
    "R4b_free_sphere_damped": dict(
        r=[1e-3, 1e-3], gap=1.05, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.3,
        spheres=[sphere("xyzXYZ"), sphere("", v0=(0.3, -0.02, 0.015), w0=(30.0, -20.0, 50.0))],
        path=[seg(40, s1={"dx": [0, 4e-6, -2e-6], "w": [0, 0, 300.0]}),
              seg(40, s1={"dx": [-3e-6, 0, 0], "w": [400.0, -200.0, 0]}),
              seg(220)]),
    # Large rigid rotations (positions on the exact circle, both spins = the pair's angular
    # velocity) about axes normal to the bond: the shear increments vanish up to YADE's
    # per-step chord-versus-arc error (r1 + r2)(sin(th) - th), th = |omega| dt = 6e-3 rad here.
    # The compressed, unsheared bond is turned by pi/2 (its shear stays ~0: 9e-6 of strain from
    # the residual), then sheared along z and turned by pi/2 about x: the stored shear strain turns
    # with the pair; its norm changes by the residual and by the first-order rotation's
    # sqrt(1 + th^2) per step (3.00e-4 -> 2.92e-4).
    "R5a_rigid_rotation": dict(
        r=[1e-3, 1e-3], gap=1.0, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.0,
        spheres=[sphere("xyzXYZ"), sphere("xyzXYZ")],
        path=[seg(1),
              seg(5, s2={"dx": [-1e-5, 0, 0]}),
              seg(262, orbit={"omega": [0, 0, QUARTER_TURN], "spin": True}),   # normal x -> y
              seg(30, s2={"dx": [0, 0, 1e-5]}),
              seg(262, orbit={"omega": [QUARTER_TURN, 0, 0], "spin": True})]),  # normal y -> z
    # Rigid rotation about oblique axes (the spins now have components along the normal, so the
    # twist half of the shear rotation acts) at |omega| dt ~ 1e-2 rad: a pre-loaded bond turned by
    # ~1.7 rad and ~1.5 rad. At this rate YADE's increment is not ~0: the step's chord, projected
    # on the step's start normal, keeps a tangential part (1 - cos th)(k.n) k_t d along the
    # axis' tangential projection, and the bond slides.
    "R5b_oblique_rotation": dict(
        r=[1e-3, 1e-3], gap=1.0, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.0,
        spheres=[sphere("xyzXYZ"), sphere("xyzXYZ")],
        path=[seg(1),
              seg(5, s2={"dx": [-1e-5, 0, 0]}),
              seg(30, s2={"dx": [0, 1e-5, 0]}),
              seg(200, orbit={"omega": [2.3e4, 3.8e4, 7.0e4], "spin": True}),   # |omega| dt = 8.3e-3 rad/step
              seg(150, orbit={"omega": [-9.0e4, 4.0e4, 2.0e4], "spin": True})]),
    # The same orbit with the spheres' rotations free: only the centres are driven round, so the
    # bond sees the normal turn without the spin (rolling) until the torques spin the spheres up.
    "R6_orbit_free_spin": dict(
        r=[1e-3, 1e-3], gap=1.0, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.0,
        spheres=[sphere("xyz"), sphere("xyz")],
        path=[seg(1), seg(300, orbit={"omega": [0, 0, 150.0], "spin": False})]),
    # Closed kinematic cycles on a damaged bond, three times: the crack is open (tension, yield
    # radius 0) while sphere 2 rolls (spin about z) by 1e-2 of shear strain, closes in 2 steps into
    # compression, is rolled back in 5 fast steps, reopens. Positions and orientations return every
    # cycle, yet the driver gets energy back (the work it does per cycle is negative): YADE's shear
    # return leaves the slip accumulated while open as "elastic" strain, so after closing the
    # friction force keeps its old direction while the slip reverses. The mechanism behind the
    # kinetic-energy blow-up of the beam in compression with rotations (docs/rotations.md).
    "R7_spin_slip_cycles": dict(
        r=[1e-3, 1e-3], gap=1.0, direction=[1, 0, 0], mats=[M_A, M_A], law={}, damping=0.0,
        spheres=[sphere("xyzXYZ"), sphere("xyzXYZ")],
        path=[seg(1), seg(30, s2={"dx": [1e-5, 0, 0]})]
        + [seg(50, s2={"w": [0, 0, 4000.0]}), seg(2, s2={"dx": [-2e-4, 0, 0]}), seg(5, s2={"w": [0, 0, -40000.0]}),
           seg(2, s2={"dx": [2e-4, 0, 0]}), seg(41)] * 3),
}


def parse_args(argv):
    names, out = [], OUT_DIR
    args = list(argv[1:])
    while args:
        a = args.pop(0)
        if a == "--out":
            out = args.pop(0)
        else:
            names.append(a)
    for n in names:
        if n not in SCENARIOS:
            raise SystemExit("unknown scenario %s (have: %s)" % (n, ", ".join(SCENARIOS)))
    return names or list(SCENARIOS), out


def rotate(v, axis_angle):
    """Rodrigues rotation of v by the rotation vector axis_angle (rad)."""
    th = axis_angle.norm()
    if th == 0:
        return Vector3(v)
    k = axis_angle / th
    return v * math.cos(th) + k.cross(v) * math.sin(th) + k * (k.dot(v)) * (1 - math.cos(th))


def run(name, sc):
    O.reset()
    r1, r2 = sc["r"]
    d0 = sc["gap"] * (r1 + r2)
    direction = Vector3(*sc["direction"]).normalized()
    mats = [O.materials.append(CpmMat(**m)) for m in sc["mats"]]
    if sc["mats"][0] == sc["mats"][1]:
        mats[1] = mats[0]  # one shared material: Ip2's "same material" branch
    b1 = O.bodies.append(utils.sphere((0, 0, 0), r1, material=mats[0]))
    b2 = O.bodies.append(utils.sphere(tuple(d0 * direction), r2, material=mats[1]))
    ids = (b1, b2)
    for i, spec in zip(ids, sc["spheres"]):
        st = O.bodies[i].state
        st.blockedDOFs = spec["blocked"]
        st.vel = Vector3(*spec["v0"])
        st.angVel = Vector3(*spec["w0"])

    # Per-step drive, expanded from the segments: (kind, data, step within segment, segment start).
    schedule = []
    for s in sc["path"]:
        for j in range(s["steps"]):
            schedule.append((s, j))
    n_steps = len(schedule)
    orbit_start = {}

    def drive():
        k = O.iter
        s, j = schedule[k]
        for which, i in enumerate(ids):
            st = O.bodies[i].state
            blocked = sc["spheres"][which]["blocked"]
            vel, ang = Vector3(st.vel), Vector3(st.angVel)
            if "orbit" in s:
                om = Vector3(*s["orbit"]["omega"])
                if j == 0:
                    # Rotate the positions the pair has at the start of the segment.
                    c = 0.5 * (O.bodies[ids[0]].state.pos + O.bodies[ids[1]].state.pos)
                    orbit_start[which] = (c, st.pos - c)
                c, rel = orbit_start[which]
                target = c + rotate(rel, om * ((j + 1) * DT))
                tvel = (target - st.pos) / DT
                tang = om if s["orbit"]["spin"] else Vector3(0, 0, 0)
            else:
                spec = s["spheres"][which]
                tvel = Vector3(*spec.get("dx", (0, 0, 0))) * (d0 / DT)
                tang = Vector3(*spec.get("w", (0, 0, 0)))
            for a in range(3):
                if "xyz"[a] in blocked:
                    vel[a] = tvel[a]
                if "XYZ"[a] in blocked:
                    ang[a] = tang[a]
            st.vel, st.angVel = vel, ang

    rows = []

    def v3(v):
        return [float(v[0]), float(v[1]), float(v[2])]

    def record():
        k = O.iter
        I = O.interactions[b1, b2] if O.interactions.has(b1, b2) else None
        row = {"k": k, "real": bool(I is not None and I.isReal)}
        if row["real"]:
            p, g = I.phys, I.geom
            row.update({
                "id1": I.id1, "made": I.iterMadeReal, "coh": bool(p.isCohesive), "L0": p.refLength,
                "epsN": p.epsN, "epsNPl": p.epsNPl, "epsT": v3(p.epsT), "epsTPl": v3(p.epsTPl),
                "kappaD": p.kappaD, "omega": p.omega, "sigmaN": p.sigmaN, "sigmaT": v3(p.sigmaT),
                "rrs": p.relResidualStrength,
                # geometry of this step (ScGeom): unit normal 1 -> 2, contact point, penetration
                # depth r1 + r2 - d, and the shear displacement increment of this step
                "normal": v3(g.normal), "contactPoint": v3(g.contactPoint), "pen": g.penetrationDepth,
                "shearInc": v3(g.shearInc),
            })
            if I.iterMadeReal == k:
                row["phys0"] = {a: getattr(p, a) for a in (
                    "E", "G", "tanFrictionAngle", "undamagedCohesion", "crossSection", "refLength", "refPD",
                    "epsCrackOnset", "relDuctility", "epsFracture", "kn", "ks", "isCohesive")}
        # O.forces still holds this step's force and torque (computed from positions x^k); the
        # states are after this step's Newton update: pos x^{k+1}, vel v^{k+1/2}, angVel w^{k+1/2},
        # ori q^{k+1} (quaternion as w, x, y, z).
        row["F1"], row["F2"] = v3(O.forces.f(b1)), v3(O.forces.f(b2))
        row["T1"], row["T2"] = v3(O.forces.t(b1)), v3(O.forces.t(b2))
        for tag, i in (("1", b1), ("2", b2)):
            st = O.bodies[i].state
            row["pos" + tag], row["vel" + tag], row["angVel" + tag] = v3(st.pos), v3(st.vel), v3(st.angVel)
            q = st.ori
            row["ori" + tag] = [q[3], q[0], q[1], q[2]]
        rows.append(row)

    bo1 = Bo1_Sphere_Aabb(aabbEnlargeFactor=INT_RADIUS)
    ig2 = Ig2_Sphere_Sphere_ScGeom(interactionDetectionFactor=INT_RADIUS)
    law = Law2_ScGeom_CpmPhys_Cpm(**sc["law"])
    O.engines = [
        PyRunner(command="drive()", iterPeriod=1, initRun=True),
        ForceResetter(),
        InsertionSortCollider([bo1]),
        InteractionLoop([ig2], [Ip2_CpmMat_CpmMat_CpmPhys()], [law]),
        NewtonIntegrator(damping=sc["damping"]),
        PyRunner(command="record()", iterPeriod=1, initRun=True),
    ]
    # PyRunner commands are evaluated in yade's __main__ namespace.
    import __main__
    __main__.drive, __main__.record = drive, record
    O.dt = DT
    O.run(1, True)
    bo1.aabbEnlargeFactor = ig2.interactionDetectionFactor = 1.0
    O.run(n_steps - 1, True)
    assert len(rows) == n_steps and all(r["real"] for r in rows), name
    assert all(r["id1"] == b1 for r in rows), "interaction order is not (sphere 1, sphere 2)"
    masses = [O.bodies[i].state.mass for i in ids]
    inertia = [O.bodies[i].state.inertia[0] for i in ids]
    return {"scenario": name, "mass": masses, "inertia": inertia, "rows": rows}


NAMES, OUT = parse_args(sys.argv)
os.makedirs(OUT, exist_ok=True)
inputs = {
    "dt": DT, "int_radius": INT_RADIUS, "reset_after_step0": True,
    "yade": "YADE %s (Debian package), -j1; drive PyRunner first, record PyRunner last" % yade.config.version,
    "units": "SI; path dx in units of d0 = gap (r1 + r2) per step, w in rad/s, omega in rad/s",
    "scenarios": SCENARIOS,
}
def write_gz(path, obj, **kw):
    # mtime=0 keeps the gzip header, hence the file, identical between reruns
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
        gz.write(json.dumps(obj, **kw).encode())


write_gz(os.path.join(OUT, "scenarios.json.gz"), inputs, indent=1)
for name in NAMES:
    res = run(name, SCENARIOS[name])
    path = os.path.join(OUT, name + ".json.gz")
    write_gz(path, res)
    last = res["rows"][-1]
    peak_w = max(max(abs(c) for c in r["angVel1"] + r["angVel2"]) for r in res["rows"])
    print("%-26s %4d steps  %7d bytes  end: epsN %.3e omega %.4f |sigmaT| %.4e  peak |angVel| %.4e rad/s"
          % (name, len(res["rows"]), os.path.getsize(path), last["epsN"], last["omega"],
             math.sqrt(sum(c * c for c in last["sigmaT"])), peak_w))
