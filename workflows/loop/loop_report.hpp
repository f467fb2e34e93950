#pragma once
// The loop's report: DIR/report/summary.md (the densities, the macro errors in repeatability
// sds, the trends with confinement, the confirmation's table, what could not be judged) and its
// plots (each test's q and volumetric strain, measured and per model; each model's residual
// against confinement), all read from loop.json's document and the models' runs.
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "workflows/loop/evaluation.hpp"

namespace workflows {

// Writes DIR/report; plots only when `plots_on` (a plot that cannot be made is said in the summary).
void write_report(const std::string& dir, const nlohmann::json& doc, const std::vector<TestEvaluation>& before,
                  const std::vector<TestEvaluation>& base_refit, const std::vector<TestEvaluation>& after,
                  double max_strain, bool plots_on);

}  // namespace workflows
