"""A skill's field as dependency-free C++ source: one header, weights inside, no libtorch.

For the default skill (a plain skill on the ``metric`` model with the coupling chart) the
field is a fixed, small computation (``graph.MetricCoupling``):

    u = (x − c)/s,  y = ψ(u) layer by layer, saving each layer's eˢ and ∂b'/∂a,
    e = y − ψ(x*),  v = −A e − β φ(‖e‖)/‖e‖ · e (``fields.radial``; β = 0: off),
    v ← J_k⁻¹ v for k = L … 1,  ẋ = s · v,

with J_k⁻¹ v = [v_a; e⁻ˢ ⊙ (v_b − (∂b'/∂a)ᵀ v_a)] (the couplings' block-triangular
Jacobians). Written out in C++ with fixed sizes, one query is a few tens of thousands of
multiply-adds and no allocation, which a real-time loop can call at kHz rates.

``export_source`` writes the header only after a compiled harness of it agreed with the
skill (``parity.py``) on the parity states; it needs a C++17 compiler ($CXX, else ``c++``,
``g++`` or ``clang++``). Other skills are exported as AOTInductor packages (``package``).
"""

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.export.graph import MetricCoupling
from ncds_drake.export.package import describe
from ncds_drake.export.parity import STATES, TOLERANCE, parity_states, reference_velocity, relative_error
from ncds_drake.fields.contraction_metric import MetricField
from ncds_drake.fields.coupling import S_MAX, CouplingChart
from ncds_drake.fields.radial import TINY
from ncds_drake.files import atomic_write
from ncds_drake.skills.base import SkillBase

SOURCE_SUFFIXES = (".hpp", ".h", ".hh")
NAMESPACE = "ncds_drake_field"


def check_exportable(skill: SkillBase) -> None:
    model = getattr(skill, "model", None)
    if skill.kind != "plain" or not isinstance(model, MetricField) or not isinstance(model.flow, CouplingChart):
        what = f"a {skill.kind} skill" + (f" on the {type(model).__name__} model" if model is not None else "")
        raise NCDSError(f"C++ source export covers plain skills on the metric model with the coupling chart (the "
                        f"default `ncds-drake train`); this is {what}: export it as a .pt2 package instead")
    if skill.dim < 2:
        raise NCDSError("C++ source export needs D >= 2 (a 1-D chart has no kept half); export a .pt2 package")


def numbers(values) -> str:
    """Doubles as C++ literals that round-trip exactly (Python's shortest repr)."""
    return ", ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).ravel())


def array(name: str, values, shape: str) -> str:
    return f"inline constexpr double {name}{shape} = {{{numbers(values)}}};\n"


def layer_arrays(steps) -> str:
    """Each weight as one [kLayers][…] array, the layers in order."""
    def stack(attribute):
        return [getattr(step, attribute).detach().double().numpy().ravel() for step in steps]
    shapes = {"omega": "[kLayers][kKeep * kFeatures]", "phase": "[kLayers][kFeatures]",
              "first": "[kLayers][kFeatures * kHidden]", "first_bias": "[kLayers][kHidden]",
              "second": "[kLayers][kHidden * 2 * kMove]", "second_bias": "[kLayers][2 * kMove]"}
    text = f"inline constexpr bool kKeepFirst[kLayers] = {{{', '.join('true' if s.keep_first else 'false' for s in steps)}}};\n"
    for attribute, shape in shapes.items():
        rows = ",\n    ".join("{" + numbers(row) + "}" for row in stack(attribute))
        name = "k" + "".join(part.capitalize() for part in attribute.split("_"))
        text += f"inline constexpr double {name}{shape} = {{\n    {rows}}};\n"
    return text


BODY = r"""
// ẋ = f(x) at one state, in the skill's units (module docstring of ncds_drake/export/source.py).
// Returns false, with xdot left as computed, when a velocity entry is not finite.
inline bool Velocity(const double* x, double* xdot) {
  double y[kDim];
  for (int i = 0; i < kDim; ++i) y[i] = (x[i] - kCenter[i]) / kScale;
  double scale[kLayers][kMove];
  double db_da[kLayers][kKeep][kMove];
  for (int l = 0; l < kLayers; ++l) {
    double* a = kKeepFirst[l] ? y : y + kMove;
    double* b = kKeepFirst[l] ? y + kKeep : y;
    const double* omega = kOmega[l];
    double sine[kFeatures], tangent[kKeep][kFeatures];
    for (int f = 0; f < kFeatures; ++f) {
      double u = kPhase[l][f];
      for (int i = 0; i < kKeep; ++i) u += a[i] * omega[i * kFeatures + f];
      sine[f] = std::sin(u);
      const double c = std::cos(u);
      for (int i = 0; i < kKeep; ++i) tangent[i][f] = c * omega[i * kFeatures + f];
    }
    double h[kHidden], dh[kKeep][kHidden];
    for (int j = 0; j < kHidden; ++j) {
      h[j] = kFirstBias[l][j];
      for (int i = 0; i < kKeep; ++i) dh[i][j] = 0.0;
    }
    for (int f = 0; f < kFeatures; ++f) {
      const double* w = kFirst[l] + f * kHidden;
      for (int j = 0; j < kHidden; ++j) h[j] += sine[f] * w[j];
      for (int i = 0; i < kKeep; ++i)
        for (int j = 0; j < kHidden; ++j) dh[i][j] += tangent[i][f] * w[j];
    }
    for (int j = 0; j < kHidden; ++j) {
      h[j] = std::tanh(h[j]);
      const double slope = 1.0 - h[j] * h[j];
      for (int i = 0; i < kKeep; ++i) dh[i][j] *= slope;
    }
    double out[2 * kMove], dout[kKeep][2 * kMove];
    for (int o = 0; o < 2 * kMove; ++o) {
      out[o] = kSecondBias[l][o];
      for (int i = 0; i < kKeep; ++i) dout[i][o] = 0.0;
    }
    for (int j = 0; j < kHidden; ++j) {
      const double* w = kSecond[l] + j * 2 * kMove;
      for (int o = 0; o < 2 * kMove; ++o) {
        out[o] += h[j] * w[o];
        for (int i = 0; i < kKeep; ++i) dout[i][o] += dh[i][j] * w[o];
      }
    }
    for (int o = 0; o < kMove; ++o) {
      const double squash = std::tanh(out[o] / kSMax);
      const double e_s = std::exp(kSMax * squash);
      scale[l][o] = e_s;
      for (int i = 0; i < kKeep; ++i)
        db_da[l][i][o] = b[o] * e_s * (1.0 - squash * squash) * dout[i][o] + dout[i][kMove + o];
      b[o] = b[o] * e_s + out[kMove + o];
    }
  }
  double v[kDim];
  for (int j = 0; j < kDim; ++j) {
    v[j] = 0.0;
    for (int i = 0; i < kDim; ++i) v[j] += (kYStar[i] - y[i]) * kRateT[i * kDim + j];
  }
  if (kRadialBeta > 0.0) {
    double r2 = kRadialTiny;
    for (int i = 0; i < kDim; ++i) r2 += (y[i] - kYStar[i]) * (y[i] - kYStar[i]);
    const double r = std::sqrt(r2);
    const double gain = kRadialBeta * std::expm1(-r / kRadialRho) * kRadialRho / r;
    for (int i = 0; i < kDim; ++i) v[i] += gain * (y[i] - kYStar[i]);
  }
  for (int l = kLayers - 1; l >= 0; --l) {
    const double* va = kKeepFirst[l] ? v : v + kMove;
    double* vb = kKeepFirst[l] ? v + kKeep : v;
    for (int o = 0; o < kMove; ++o) {
      double r = vb[o];
      for (int i = 0; i < kKeep; ++i) r -= va[i] * db_da[l][i][o];
      vb[o] = r / scale[l][o];
    }
  }
  bool finite = true;
  for (int j = 0; j < kDim; ++j) {
    xdot[j] = kScale * v[j];
    finite = finite && std::isfinite(xdot[j]);
  }
  return finite;
}
"""


def source_text(skill: SkillBase, name: str) -> str:
    """The header for ``skill`` (checked by ``check_exportable``)."""
    field = MetricCoupling(skill.to(torch.float64).model).double()     # a float64 copy: the skill stays as it is
    steps = list(field.steps)
    k, m = steps[0].k, steps[0].m
    first = steps[0]
    meta = describe(skill)
    lines = [f"// {name}: the velocity field of an ncds-drake skill as C++ (ncds-drake export SKILL --out {name}).",
             f"// kind {meta['kind']}, model {meta['model']}, D = {meta['dim']}, units {meta['units']}, "
             f"dataset {meta['dataset']}; ncds-drake {meta['ncds_drake_version']}, torch {meta['torch_version']}.",
             "// Generated: edit the skill and export again, not this file. C++17, no dependencies.",
             "#pragma once", "", "#include <cmath>", "", f"namespace {NAMESPACE} {{", "",
             "inline constexpr const char* kFormat = \"ncds-drake-field-source\";",
             "inline constexpr int kFormatVersion = 1;",
             f"inline constexpr const char* kUnits = \"{meta['units']}\";",
             f"inline constexpr int kDim = {skill.dim};",
             f"inline constexpr int kKeep = {k};",
             f"inline constexpr int kMove = {m};",
             f"inline constexpr int kLayers = {len(steps)};",
             f"inline constexpr int kFeatures = {first.phase.numel()};",
             f"inline constexpr int kHidden = {first.first_bias.numel()};",
             f"inline constexpr double kSMax = {S_MAX!r};",
             f"inline constexpr double kScale = {float(skill.scale)!r};", ""]
    text = "\n".join(lines)
    text += array("kCenter", skill.center.detach().double().numpy(), "[kDim]")
    text += array("kTarget", skill.target, "[kDim]")
    text += array("kStart", skill.dataset.positions[0][0], "[kDim]")
    text += f"inline constexpr double kDt = {float(skill.dataset.dt)!r};\n"
    text += array("kYStar", field.chart_velocity.y_star.numpy(), "[kDim]")
    text += array("kRateT", field.chart_velocity.rate_t.numpy(), "[kDim * kDim]")
    beta, rho = field.chart_velocity.beta, field.chart_velocity.rho
    text += (f"inline constexpr double kRadialBeta = {beta!r};\n"
             f"inline constexpr double kRadialRho = {rho!r};\n"
             f"inline constexpr double kRadialTiny = {TINY!r};\n")
    text += layer_arrays(steps)
    return text + BODY + f"\n}}  // namespace {NAMESPACE}\n"


HARNESS = r"""
#include <cstdio>
#include <vector>
#include "field.hpp"
// Reads states (N × kDim doubles) from argv[1], writes their velocities to argv[2].
int main(int argc, char** argv) {
  if (argc != 3) return 2;
  std::FILE* in = std::fopen(argv[1], "rb");
  std::vector<double> x;
  double value;
  while (std::fread(&value, sizeof value, 1, in) == 1) x.push_back(value);
  std::fclose(in);
  std::vector<double> v(x.size());
  for (std::size_t k = 0; k + ncds_drake_field::kDim <= x.size(); k += ncds_drake_field::kDim)
    ncds_drake_field::Velocity(&x[k], &v[k]);
  std::FILE* out = std::fopen(argv[2], "wb");
  std::fwrite(v.data(), sizeof(double), v.size(), out);
  std::fclose(out);
  return 0;
}
"""


def compiler() -> str:
    for candidate in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if candidate and shutil.which(candidate):
            return candidate
    raise NCDSError("C++ source export checks the generated code by compiling it and needs a C++17 compiler: set "
                    "$CXX or install g++ or clang++")


def compiled_velocity(text: str, states: np.ndarray, folder: Path) -> np.ndarray:
    """The generated field's velocities at ``states``, from a harness built with the compiler."""
    (folder / "field.hpp").write_text(text)
    (folder / "harness.cpp").write_text(HARNESS)
    binary = folder / "harness"
    build = subprocess.run([compiler(), "-std=c++17", "-O2", str(folder / "harness.cpp"), "-o", str(binary)],
                           capture_output=True, text=True, timeout=600)
    if build.returncode != 0:
        raise NCDSError(f"the generated C++ did not compile ({compiler()}): {build.stderr.strip()[:400]}")
    np.ascontiguousarray(states, dtype=np.float64).tofile(folder / "states.bin")
    run = subprocess.run([str(binary), str(folder / "states.bin"), str(folder / "velocity.bin")],
                         capture_output=True, timeout=600)
    if run.returncode != 0:
        raise NCDSError(f"the generated C++ harness failed (exit {run.returncode})")
    return np.fromfile(folder / "velocity.bin", dtype=np.float64).reshape(states.shape)


def export_source(skill: SkillBase, path, *, tolerance: float = TOLERANCE, seed: int = 0) -> float:
    """Write ``skill``'s field as the C++ header ``path`` (module docstring) once it matched
    the skill on the parity states; returns that largest relative error."""
    check_exportable(skill)
    path = Path(path)
    text = source_text(skill, path.name)
    states = parity_states(skill, seed=seed)
    with tempfile.TemporaryDirectory(prefix="ncds-export-") as folder:
        velocity = compiled_velocity(text, states, Path(folder))
    error = relative_error(velocity, reference_velocity(skill, states))
    if not error <= tolerance:
        raise NCDSError(f"the generated C++ differs from the skill by {error:.3e} (relative, {STATES} states), more "
                        f"than the tolerance {tolerance:g}; nothing written")
    atomic_write(path, lambda f: f.write(text))
    return error
