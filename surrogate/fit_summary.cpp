#include "surrogate/fit_summary.hpp"

#include <sstream>
#include <stdexcept>

namespace surrogate {

std::string_view to_string(RobustLoss loss) {
  switch (loss) {
    case RobustLoss::kNone:
      return "none";
    case RobustLoss::kHuber:
      return "huber";
    case RobustLoss::kCauchy:
      return "cauchy";
  }
  return "none";
}

RobustLoss parse_robust_loss(std::string_view text) {
  if (text == "none") return RobustLoss::kNone;
  if (text == "huber") return RobustLoss::kHuber;
  if (text == "cauchy") return RobustLoss::kCauchy;
  throw std::invalid_argument("unknown robust loss '" + std::string(text) +
                              "' (expected none, huber or cauchy)");
}

std::string_view to_string(LooMethod method) {
  switch (method) {
    case LooMethod::kNotComputed:
      return "not_computed";
    case LooMethod::kHatMatrix:
      return "hat_matrix";
    case LooMethod::kRefit:
      return "refit";
  }
  return "not_computed";
}

LooMethod parse_loo_method(std::string_view text) {
  if (text == "not_computed") return LooMethod::kNotComputed;
  if (text == "hat_matrix") return LooMethod::kHatMatrix;
  if (text == "refit") return LooMethod::kRefit;
  throw std::invalid_argument("unknown leave-one-out method '" + std::string(text) +
                              "' (expected not_computed, hat_matrix or refit)");
}

std::string FitSummary::brief_report() const {
  std::ostringstream out;
  out << "n=" << n_points << " rmse=" << rmse << " rmse_output=" << rmse_output
      << " Q2_LOO=" << q2_loo << " (" << to_string(loo_method) << ") loss=" << to_string(loss);
  if (loss != RobustLoss::kNone) out << "(" << loss_scale << ")";
  return out.str();
}

}  // namespace surrogate
