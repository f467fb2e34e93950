#!/usr/bin/env bash
# `make demo`: the paper's case (Labenne sand, Table B) in one triaxial test at 100 kPa, printed
# beside the paper's targets (Table A). DEMO_PARTICLES sets the sample size (default 2000).
set -euo pipefail
build=${1:-build}
out=${DEMO_OUT:-out/demo-labenne}
particles=${DEMO_PARTICLES:-2000}
"$build/workflows/demcal" triaxial --config data/labenne/labenne.toml --particles "$particles" \
  --confinement-kPa 100 --out "$out"
/usr/bin/env python3 - "$out/macro.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
rows = [("E (E50) [MPa]", "E_MPa", 96.0), ("Poisson's ratio", "nu", 0.28),
        ("friction angle [deg]", "phi_peak_deg", 36.5), ("dilation angle [deg]", "psi_deg", 11.4),
        ("porosity", "porosity", 0.40)]
print("\nLabenne sand at 100 kPa: demcal with Table B  vs  the paper's Table A")
print(f"{'property':24s}{'demcal':>10s}{'Table A':>10s}")
for name, key, target in rows:
    print(f"{name:24s}{m[key]:10.3g}{target:10.3g}")
print(f"{'q_peak [kPa]':24s}{m['q_peak_kPa']:10.4g}{'-':>10s}")
print(f"{'q_residual [kPa]':24s}{m['q_residual_kPa']:10.4g}{'-':>10s}")
print(f"\n{m['particles']} spheres, {m['steps']} steps, {m['wall_s']:.0f} s, "
      f"{m['particle_steps_per_s']:.3g} particle-steps/s; outputs in {sys.argv[1].rsplit('/',1)[0]}/")
PY

# Then the calibration: noise floor -> sweep -> fit -> invert -> DEM verification (replicate
# mean) at 100 kPa -> DEM predictions at 200 and 300 kPa (data/labenne/calibrate.toml; runs side
# by side). DEMO_CALIBRATE=0 skips it. Quick mode: DEMO_CALIBRATE_PARTICLES (1000) spheres on
# the densest packing, not the config's noise-sized 12 000 at Table A's porosity (a walled cloud of
# 1000 packs no denser than about 0.415), so that the demo takes minutes; its verdict is below the
# noise and says so.
if [ "${DEMO_CALIBRATE:-1}" != 0 ]; then
  cal_particles=${DEMO_CALIBRATE_PARTICLES:-1000}
  echo "calibration in quick mode: $cal_particles spheres on the densest packing (the config's" \
       "default, sized by the noise, is 12 000 at Table A's porosity 0.40)"
  "$build/workflows/demcal" calibrate --config data/labenne/calibrate.toml --threads 1 \
    --particles "$cal_particles" --set sample.target_porosity=0 \
    --out "${DEMO_CALIBRATE_OUT:-out/demo-calibrate-labenne}"
  cal_out=${DEMO_CALIBRATE_OUT:-out/demo-calibrate-labenne}
  echo "report: $cal_out/report/summary.md"
  # The verdict last, as the calibration's own console and summary say it.
  /usr/bin/env python3 -c 'import json,sys; print("calibration (quick mode, %s spheres):" % sys.argv[2], json.load(open(sys.argv[1]))["verdict"])' \
    "$cal_out/calibration.json" "$cal_particles"
fi
