# The triaxial test of `demcal triaxial` in YADE (2023.02a, Debian `yade`), for the peer
# comparison of issue 3. Same law (CohFrictMat with the moment law switched on), same sample
# recipe (uniform radii +-30 %, frictionless servo compaction to sigma3, then friction mu),
# same test (frictionless walls, lateral servo at sigma3, constant axial strain rate, Cundall
# damping 0.2). Run:
#
#   yade -n -x workflows/peers/yade_triaxial.py N SEED OUT.csv [MAX_STRAIN] [STRAIN_RATE]
#
# and read the curve with `demcal macro --curve OUT.csv`. Mapping of the parameters (YADE's
# Ip2_CohFrictMat_CohFrictMat_CohFrictPhys): k_n = 2 E R1 R2 / (R1 + R2), so young = K^n / 2
# gives k_n = K^n/2 * harmonic-mean radius where demcal uses the arithmetic mean (equal for equal
# radii); k_s = poisson * k_n, so poisson = alpha; k_r = alphaKr * k_s * R1 R2 (demcal: r_mean^2);
# the rolling cap is etaRoll * min(R1, R2) * |F_n| (demcal: the mean radius). Walls: the same
# young, friction 0, no moment (momentRotationLaw False on the walls' material).
import math
import sys

from yade import O, utils, pack
from yade.wrapper import (CohFrictMat, ForceResetter, InsertionSortCollider, Bo1_Sphere_Aabb,
                          Bo1_Box_Aabb, InteractionLoop, Ig2_Sphere_Sphere_ScGeom6D,
                          Ig2_Box_Sphere_ScGeom6D, Ip2_CohFrictMat_CohFrictMat_CohFrictPhys,
                          Law2_ScGeom6D_CohFrictPhys_CohesionMoment, NewtonIntegrator,
                          TriaxialStressController)
from yade.minieigenHP import Vector3

n_spheres = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 1
out_csv = sys.argv[3] if len(sys.argv) > 3 else "yade_curve.csv"
max_strain = float(sys.argv[4]) if len(sys.argv) > 4 else 0.2
# demcal's rate at I = 1e-3, 100 kPa, d = 2 mm, rho = 2650: I sqrt(p/rho)/d = 3.07 /s.
strain_rate = float(sys.argv[5]) if len(sys.argv) > 5 else 3.07

# Labenne, Table B of the paper.
kn_Pa, alpha, mu_deg, beta_r, eta_r, density = 9.6e8, 0.04, 30.0, 0.12, 1.0, 2650.0
sigma3_Pa = 100e3
mean_radius = 1e-3

O.materials.append(CohFrictMat(young=kn_Pa / 2, poisson=alpha, frictionAngle=0.0,
                               density=density, alphaKr=beta_r, alphaKtw=0.0, etaRoll=eta_r,
                               etaTwist=0.0, momentRotationLaw=True, isCohesive=False,
                               label="grains"))
O.materials.append(CohFrictMat(young=kn_Pa / 2, poisson=alpha, frictionAngle=0.0, density=0,
                               momentRotationLaw=False, isCohesive=False, label="walls"))

# A loose cloud in a cube sized for an initial solid fraction of about 0.25 (as demcal).
solid_volume = n_spheres * 4.0 / 3.0 * math.pi * mean_radius**3 * (1 + 0.3**2)
side = (solid_volume / 0.25) ** (1.0 / 3.0)
lo, hi = Vector3(0, 0, 0), Vector3(side, side, side)
walls = utils.aabbWalls([lo, hi], thickness=0, material="walls")
O.bodies.append(walls)
sp = pack.SpherePack()
sp.makeCloud(lo, hi, mean_radius, 0.3, n_spheres, False, seed=seed)
O.bodies.append([utils.sphere(c, r, material="grains") for c, r in sp])

triax = TriaxialStressController(thickness=0, stressMask=7, internalCompaction=False,
                                 goal1=-sigma3_Pa, goal2=-sigma3_Pa, goal3=-sigma3_Pa,
                                 max_vel=20 * strain_rate * side)
law = Law2_ScGeom6D_CohFrictPhys_CohesionMoment(useIncrementalForm=True,
                                                always_use_moment_law=True)
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom6D(), Ig2_Box_Sphere_ScGeom6D()],
                    [Ip2_CohFrictMat_CohFrictMat_CohFrictPhys()], [law]),
    triax,
    NewtonIntegrator(damping=0.7),
]
# demcal's step: 0.3 sqrt(m_min / k_max), k_max including the rotational shear/rolling terms.
r_min = mean_radius * 0.7
m_min = density * 4.0 / 3.0 * math.pi * r_min**3
O.dt = 0.3 * math.sqrt(m_min / (kn_Pa / 2 * 1.3 * mean_radius * 2))

# Compaction, frictionless, to sigma3 (unbalanced force < 0.05, stresses within 1 %).
while True:
    O.run(1000, True)
    err = max(abs(-triax.stress(triax.wall_right_id)[0] - sigma3_Pa),
              abs(-triax.stress(triax.wall_top_id)[1] - sigma3_Pa),
              abs(-triax.stress(triax.wall_front_id)[2] - sigma3_Pa)) / sigma3_Pa
    if utils.unbalancedForce() < 0.05 and err < 0.01:
        break
# Test friction, then equilibrium at damping 0.2 (unbalanced < 0.01).
utils.setContactFriction(math.radians(mu_deg))
for m in O.materials:
    if m.label == "grains":
        m.frictionAngle = math.radians(mu_deg)
O.engines[-1].damping = 0.2
while True:
    O.run(1000, True)
    if utils.unbalancedForce() < 0.01:
        break
porosity = utils.porosity()
print("yade: porosity before shear %.4f, %d steps" % (porosity, O.iter), flush=True)

# Shear: y is the axial direction (walls bottom/top), x and z hold sigma3.
triax.stressMask = 5
triax.goal2 = -strain_rate
triax.max_vel = 10 * strain_rate * side
h0, w0, d0 = triax.height, triax.width, triax.depth
v0 = h0 * w0 * d0
with open(out_csv, "w") as f:
    f.write("# yade %s triaxial: %d spheres, seed %d, porosity %.5f\n" % (
        "2023.02a", n_spheres, seed, porosity))
    f.write("axial_strain,volumetric_strain,q_kPa,sigma1_kPa,sigma3_kPa\n")
    next_row = 0.0
    while True:
        eps_a = (h0 - triax.height) / h0
        if eps_a >= next_row:
            s1 = -triax.stress(triax.wall_top_id)[1] / 1e3
            s3 = -0.5 * (triax.stress(triax.wall_right_id)[0] +
                         triax.stress(triax.wall_front_id)[2]) / 1e3
            ev = (v0 - triax.height * triax.width * triax.depth) / v0
            f.write("%.9g,%.9g,%.9g,%.9g,%.9g\n" % (eps_a, ev, s1 - s3, s1, s3))
            next_row += 1e-4 if eps_a < 0.01 else 5e-4
            if eps_a >= max_strain:
                break
        O.run(20, True)
print("yade: done, %d steps" % O.iter, flush=True)
