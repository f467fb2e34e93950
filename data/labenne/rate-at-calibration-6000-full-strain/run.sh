#!/usr/bin/env bash
# The loading rate at the verified Labenne estimate: the same 4 samples (6000 spheres, prepared
# by `demcal noise` at inertial number 1e-3) sheared at I = 5e-4, 1e-3 and 2e-3. Writes
# OUT/rate-I-seedS/macro.json; runs.csv in this folder was collected from them.
#   bash data/labenne/rate-at-calibration-6000-full-strain/run.sh out/rate   (from the repository root)
set -euo pipefail
out=${1:?usage: run.sh OUT}
demcal=${DEMCAL:-build/workflows/demcal}
estimate=(--set material.kn_Pa=2510094966.0642514 --set material.alpha=0.20187221541558004
          --set material.mu_deg=27.378941307782746 --set material.beta_r=0.04541732575816872
          --set material.eta_r=0.24010452831920995 --set sample.preparation_mu_guess_deg=4.603130851524746)
"$demcal" noise --config data/labenne/calibrate.toml --sizes 6000 --replicates 4 --threads 1 \
  --side-by-side 2 "${estimate[@]}" --set triaxial.end_after_features_strain=0 --out "$out/noise"
for rate in 5e-4 1e-3 2e-3; do
  for seed in 1 2 3 4; do
    sample="$out/noise/n6000/sample-seed$seed.h5"
    [ "$seed" = 1 ] && sample="$out/noise/n6000/sample.h5"
    "$demcal" triaxial --config data/labenne/labenne.toml --particles 6000 --threads 1 \
      --max-axial-strain 0.1 --seed "$seed" --set sample.target_porosity=0.40 \
      --set sample.porosity_region=core --set sample.compaction=uniform "${estimate[@]}" \
      --set sample.load_from="$sample" --set triaxial.inertial_number="$rate" \
      --out "$out/rate-$rate-seed$seed" > "$out/rate-$rate-seed$seed.log" 2>&1 &
    if [ "$seed" = 2 ] || [ "$seed" = 4 ]; then wait; fi
  done
done
