# Drained triaxial compression of a polydisperse sphere packing in YADE,
# Hertz-Mindlin contacts with a rolling-resistance moment.
#
#   yade -n -x make_curves.py SIGMA3_KPA SEED [MAX_AXIAL_STRAIN] [OUT.csv] [STRAIN_RATE]
#
# Writes OUT.csv (default yade_s<SIGMA3>.csv) with the header
#   axial_strain,volumetric_strain,q_kPa,sigma1_kPa,sigma3_kPa
# strains as fractions (compression and contraction positive, engineering
# strains from the wall positions at the start of shearing), stresses in kPa
# (compression positive), and OUT.log with the run's state and wall times.
import sys, time, math
from yade import pack, utils

args = [a for a in sys.argv[1:]]
SIGMA3 = float(args[0]) * 1e3            # Pa
SEED = int(args[1])
EPS_MAX = float(args[2]) if len(args) > 2 else 0.20
OUT = args[3] if len(args) > 3 else 'yade_s%d.csv' % int(round(SIGMA3 / 1e3))
LOG = OUT[:-4] + '.log' if OUT.endswith('.csv') else OUT + '.log'

# ---- parameters (all SI) -------------------------------------------------
N_SPHERES = 1200
R_REL_FUZZ = 0.4          # radii uniform in rMean*(1 +- 0.4): size ratio 2.33
BOX = 0.011               # cubic box edge [m]; walls stay put while radii grow
R_MEAN0 = 0.38e-3         # initial mean radius of the gas-like cloud [m]
YOUNG = 3.0e8             # grain Young's modulus [Pa] (softened, see README)
POISSON = 0.25
DENSITY = 2650.0          # [kg/m3], no density scaling
MU_COMPACT = 0.05         # interparticle friction during compaction
MU_SHEAR = 0.5            # interparticle friction during shearing (26.57 deg)
ETA_COMPACT = 0.01        # rolling-resistance coefficient during compaction
ETA_SHEAR = 0.1           # rolling-resistance coefficient during shearing
KROT = 2.0e-4             # rolling (bending) stiffness [N.m/rad]
KTWIST = 0.0              # twisting stiffness [N.m/rad]
DAMPING = 0.2             # NewtonIntegrator local (non-viscous) damping
STRAIN_RATE = float(args[4]) if len(args) > 4 else 1.0   # axial strain rate [1/s]
N_ROWS = 300

t_start = time.time()
logf = open(LOG, 'w')
def log(*a):
    s = ' '.join(str(x) for x in a)
    print(s); logf.write(s + '\n'); logf.flush()

log('sigma3_Pa', SIGMA3, 'seed', SEED, 'eps_max', EPS_MAX, 'rate', STRAIN_RATE)

O.materials.append(FrictMat(young=YOUNG, poisson=POISSON, density=DENSITY,
                            frictionAngle=math.atan(MU_COMPACT), label='grains'))
O.materials.append(FrictMat(young=YOUNG, poisson=POISSON, density=0,
                            frictionAngle=0.0, label='walls'))

mn, mx = Vector3(0, 0, 0), Vector3(BOX, BOX, BOX)
walls = aabbWalls([mn, mx], thickness=0, material='walls')
wallIds = O.bodies.append(walls)

sp = pack.SpherePack()
nGen = sp.makeCloud(minCorner=mn, maxCorner=mx, rMean=R_MEAN0, rRelFuzz=R_REL_FUZZ,
                    num=N_SPHERES, seed=SEED)
sp.toSimulation(material='grains')
log('spheres generated', nGen)

ip2 = Ip2_FrictMat_FrictMat_MindlinPhys(krot=KROT, ktwist=KTWIST, eta=ETA_COMPACT)
law = Law2_ScGeom_MindlinPhys_Mindlin(includeMoment=True)
triax = TriaxialStressController(
    maxMultiplier=1. + 4e4 / YOUNG,
    finalMaxMultiplier=1. + 4e3 / YOUNG,
    thickness=0, stressMask=7, internalCompaction=True)
newton = NewtonIntegrator(damping=DAMPING)
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom6D(), Ig2_Box_Sphere_ScGeom6D()],
                    [ip2], [law]),
    GlobalStiffnessTimeStepper(active=1, timeStepUpdateInterval=100,
                               timestepSafetyCoefficient=0.8),
    triax,
    newton,
]
O.dt = .5 * PWaveTimeStep()

def sph():
    return [b for b in O.bodies if isinstance(b.shape, Sphere)]

# ---- 1. isotropic compaction (radius expansion) at low friction ----------
triax.goal1 = triax.goal2 = triax.goal3 = -SIGMA3
t0 = time.time()
while True:
    O.run(1000, True)
    unb = unbalancedForce()
    ms = -triax.meanStress
    if O.iter % 10000 == 0:
        log('compact iter', O.iter, 'unb %.4f' % unb, 'mean stress %.1f' % ms,
            'dt %.3g' % O.dt)
    if unb < 0.01 and abs(ms - SIGMA3) / SIGMA3 < 0.002:
        break
t_compact = time.time() - t0
por = porosity()
log('compaction done: iter', O.iter, 'porosity %.4f' % por, 'void ratio %.4f' % (por / (1 - por)),
    'wall time %.1f s' % t_compact)

# ---- 2. stabilise with shear friction and rolling resistance --------------
triax.internalCompaction = False
setContactFriction(math.atan(MU_SHEAR))
ip2.eta = ETA_SHEAR
for i in O.interactions:
    if i.isReal:
        i.phys.maxBendPl *= ETA_SHEAR / ETA_COMPACT
t0 = time.time()
while True:
    O.run(1000, True)
    unb = unbalancedForce()
    ms = -triax.meanStress
    if unb < 0.005 and abs(ms - SIGMA3) / SIGMA3 < 0.002:
        break
t_stab = time.time() - t0
por = porosity()
radii = [b.shape.radius for b in sph()]
d_mean = 2 * sum(radii) / len(radii)
e0 = por / (1 - por)
log('stabilised: iter', O.iter, 'porosity %.4f' % por, 'void ratio %.4f' % e0,
    'mean diameter %.4g m' % d_mean, 'dmax/dmin %.3f' % (max(radii) / min(radii)),
    'coordination %.3f' % avgNumInteractions(), 'wall time %.1f s' % t_stab)

# ---- 3. drained shear: sigma3 constant on x and z, strain rate on y ------
triax.stressMask = 5
triax.goal1 = -SIGMA3
triax.goal3 = -SIGMA3
triax.goal2 = -STRAIN_RATE
h0, w0, d0 = triax.height, triax.width, triax.depth
V0 = h0 * w0 * d0
log('inertial number I = rate*d*sqrt(rho/sigma3) = %.3g' %
    (STRAIN_RATE * d_mean * math.sqrt(DENSITY / SIGMA3)))

def state():
    h, w, d = triax.height, triax.width, triax.depth
    ea = 1 - h / h0
    ev = 1 - h * w * d / V0
    # mean of the normal stresses on the two walls of each direction
    # (compression positive whatever the sign convention of stress())
    s1 = 0.5 * (abs(triax.stress(triax.wall_top_id)[1]) + abs(triax.stress(triax.wall_bottom_id)[1]))
    s3 = 0.25 * (abs(triax.stress(triax.wall_right_id)[0]) + abs(triax.stress(triax.wall_left_id)[0])
                 + abs(triax.stress(triax.wall_front_id)[2]) + abs(triax.stress(triax.wall_back_id)[2]))
    return ea, ev, s1, s3

log('wall stress vectors at start of shear:',
    [tuple(round(c, 1) for c in triax.stress(k)) for k in wallIds])
rows = []
ea, ev, s1, s3 = state()
rows.append((ea, ev, s1, s3))
step = EPS_MAX / N_ROWS
nxt = step
t0 = time.time()
while True:
    O.run(100, True)
    ea, ev, s1, s3 = state()
    if ea >= nxt - 1e-12:
        rows.append((ea, ev, s1, s3))
        while nxt <= ea:
            nxt += step
        if len(rows) % 30 == 0:
            log('shear eps_a %.4f eps_v %.5f q %.2f kPa s3 %.2f kPa iter %d wall %.0f s unb %.4f' %
                (ea, ev, (s1 - s3) / 1e3, s3 / 1e3, O.iter, time.time() - t0, unbalancedForce()))
    if ea >= EPS_MAX - 1e-12:
        break
t_shear = time.time() - t0

with open(OUT, 'w') as f:
    f.write('axial_strain,volumetric_strain,q_kPa,sigma1_kPa,sigma3_kPa\n')
    for ea, ev, s1, s3 in rows:
        f.write('%.6f,%.6f,%.4f,%.4f,%.4f\n' % (ea, ev, (s1 - s3) / 1e3, s1 / 1e3, s3 / 1e3))
log('rows', len(rows), 'iterations', O.iter)
log('wall times [s]: compaction %.1f stabilisation %.1f shear %.1f total %.1f' %
    (t_compact, t_stab, t_shear, time.time() - t_start))
logf.close()
