// A C++ program that follows an exported ncds-drake field (`ncds-drake export SKILL --out FILE.pt2`)
// with libtorch's AOTIModelPackageLoader: no Python. It checks the file's metadata, integrates
// ẋ = f(x) from the first demonstration's start by RK4 at the demonstrations' sampling interval,
// stops if the field returns a non-finite velocity, and times single queries.
//
// Build against the libtorch inside the torch wheel (docs/export.md):
//   TORCH=$(python -c "import torch, os; print(os.path.dirname(torch.__file__))")
//   g++ -std=c++20 -O2 examples/exported_field.cpp -o exported_field \
//       -I$TORCH/include -L$TORCH/lib -ltorch -ltorch_cpu -lc10 -Wl,-rpath,$TORCH/lib
// Run:
//   ./exported_field angle.pt2 [steps]

#include <ATen/ops/from_blob.h>
#include <torch/csrc/inductor/aoti_package/model_package_loader.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

namespace {

constexpr const char* kFormat = "ncds-drake-field";
constexpr const char* kVersion = "1";

// The metadata stores vectors as JSON lists of numbers, e.g. "[-25.1, 3.0]".
std::vector<double> ParseList(std::string text) {
  for (char& c : text) {
    if (c == '[' || c == ']' || c == ',') c = ' ';
  }
  std::vector<double> values;
  std::istringstream in(text);
  double v;
  while (in >> v) values.push_back(v);
  return values;
}

int Fail(const std::string& message) {
  std::cerr << "exported_field: error: " << message << "\n";
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) return Fail("usage: exported_field FILE.pt2 [steps]");
  const std::string path = argv[1];
  const int steps = argc > 2 ? std::atoi(argv[2]) : 2000;

  // Check what the file is before loading its compiled code.
  std::unordered_map<std::string, std::string> meta;
  try {
    meta = torch::inductor::AOTIModelPackageLoader::load_metadata_from_package(path, "model");
  } catch (const std::exception&) {
    return Fail(path + ": not a readable AOTInductor package");
  }
  if (meta["format"] != kFormat) return Fail(path + ": not an ncds-drake exported field");
  if (meta["format_version"] != kVersion) {
    return Fail(path + ": exported field format version " + meta["format_version"] + ", this program reads " +
                kVersion);
  }
  int64_t dim = 0;
  double dt = 0;
  std::vector<double> start, target;
  try {
    dim = std::stoll(meta.at("dim"));
    dt = std::stod(meta.at("dt"));
    start = ParseList(meta.at("start"));
    target = ParseList(meta.at("target"));
  } catch (const std::exception&) {
    return Fail(path + ": its metadata lacks dim, dt, start or target (or one is not a number)");
  }
  if (dim < 1 || !(dt > 0) || static_cast<int64_t>(start.size()) != dim ||
      static_cast<int64_t>(target.size()) != dim) {
    return Fail(path + ": expected dim >= 1, dt > 0, and start and target of dim entries in its metadata");
  }

  // One caller thread: no locking inside the runner. The state lives in plain arrays, as in a
  // controller; the input tensor is a view of it and the output is read in place.
  torch::inductor::AOTIModelPackageLoader loader(path, "model", /*run_single_threaded=*/true);
  const auto options = at::TensorOptions().dtype(at::kDouble);
  std::vector<double> probe(dim);
  auto field = [&](const std::vector<double>& x, std::vector<double>& xdot) {
    const at::Tensor out = loader.run({at::from_blob(const_cast<double*>(x.data()), {1, dim}, options)})[0];
    const double* v = out.data_ptr<double>();
    for (int64_t j = 0; j < dim; ++j) xdot[j] = v[j];
  };

  std::vector<double> x = start, k1(dim), k2(dim), k3(dim), k4(dim);
  auto along = [&](const std::vector<double>& k, double h) {
    for (int64_t j = 0; j < dim; ++j) probe[j] = x[j] + h * k[j];
    return probe;
  };
  for (int i = 0; i < steps; ++i) {
    field(x, k1);
    field(along(k1, 0.5 * dt), k2);
    field(along(k2, 0.5 * dt), k3);
    field(along(k3, dt), k4);
    for (int64_t j = 0; j < dim; ++j) {
      const double step = dt / 6.0 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]);
      if (!std::isfinite(step)) {
        return Fail("the field returned a non-finite velocity at step " + std::to_string(i) +
                    "; stopped commanding");
      }
      x[j] += step;
    }
  }

  // The median of 2000 single queries, timed one by one (as the Python benchmark does), so a
  // busy moment on the machine does not count.
  std::vector<double> times;
  for (int i = 0; i < 2000; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    field(x, k1);
    times.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
  }
  std::nth_element(times.begin(), times.begin() + times.size() / 2, times.end());
  const double us = times[times.size() / 2];

  double distance = 0;
  for (int64_t j = 0; j < dim; ++j) distance += (x[j] - target[j]) * (x[j] - target[j]);
  std::cout << meta["kind"] << " skill (" << meta["model"] << ", D=" << dim << ", " << meta["units"] << "): "
            << steps << " RK4 steps of " << dt << " s from the first demonstration's start end at [";
  std::cout.precision(17);
  for (int64_t j = 0; j < dim; ++j) std::cout << (j ? ", " : "") << x[j];
  std::cout.precision(6);
  std::cout << "], " << std::sqrt(distance) << " " << meta["units"] << " from the target; one query " << us << " us\n";
  return 0;
}
