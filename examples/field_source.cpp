// A C++ program that follows a skill exported as source (`ncds-drake export SKILL --out field.hpp`):
// no libtorch, no Python, nothing but the header. It integrates ẋ = f(x) from the first
// demonstration's start by RK4 at the demonstrations' sampling interval, stops if the field
// returns a non-finite velocity, and times single queries.
//
// Build (the header's folder on the include path):
//   g++ -std=c++17 -O2 -I. examples/field_source.cpp -o field_source
// Run:
//   ./field_source [steps]

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <iostream>
#include <vector>

#include "field.hpp"

namespace field = ncds_drake_field;

int main(int argc, char** argv) {
  const int steps = argc > 1 ? std::atoi(argv[1]) : 2000;
  double x[field::kDim], k1[field::kDim], k2[field::kDim], k3[field::kDim], k4[field::kDim], tmp[field::kDim];
  std::copy(field::kStart, field::kStart + field::kDim, x);
  const double h = field::kDt;
  for (int n = 0; n < steps; ++n) {
    bool ok = field::Velocity(x, k1);
    for (int i = 0; i < field::kDim; ++i) tmp[i] = x[i] + 0.5 * h * k1[i];
    ok = field::Velocity(tmp, k2) && ok;
    for (int i = 0; i < field::kDim; ++i) tmp[i] = x[i] + 0.5 * h * k2[i];
    ok = field::Velocity(tmp, k3) && ok;
    for (int i = 0; i < field::kDim; ++i) tmp[i] = x[i] + h * k3[i];
    ok = field::Velocity(tmp, k4) && ok;
    if (!ok) {
      std::cerr << "field_source: error: the field returned a non-finite velocity at step " << n << "\n";
      return 1;
    }
    for (int i = 0; i < field::kDim; ++i) x[i] += h / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
  }
  double error = 0.0;
  std::cout.precision(17);
  std::cout << "after " << steps << " RK4 steps of " << h << " s: end at [";
  for (int i = 0; i < field::kDim; ++i) {
    error += (x[i] - field::kTarget[i]) * (x[i] - field::kTarget[i]);
    std::cout << (i ? ", " : "") << x[i];
  }
  std::cout.precision(6);
  std::cout << "], " << std::sqrt(error) << " " << field::kUnits << " from the target\n";

  // Single queries, timed one by one; the median is what one control period pays.
  std::vector<double> ms;
  double sink = 0.0;
  for (int n = 0; n < 2000; ++n) {
    tmp[0] = field::kStart[0] + 1e-3 * n;
    const auto start = std::chrono::steady_clock::now();
    field::Velocity(tmp, k1);
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
    sink += k1[0];
  }
  std::nth_element(ms.begin(), ms.begin() + ms.size() / 2, ms.end());
  std::cout << "one query: median " << ms[ms.size() / 2] << " ms (checksum " << sink << ")\n";
  return 0;
}
