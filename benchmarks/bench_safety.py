"""Riemannian safety regions (paper Sec. "Latent obstacle avoidance and Riemannian safety
regions"): obstacle entries, reaching and spurious attractors over many starts, the
calibration of α and its boundary error, and the time of one modulated query.

Sections (docs/benchmarks/safety.md; figures and results.json in docs/results/safety/):

* **Starts.** A latent grid and random codes from a box 1.5× the demonstrations' latent box,
  decoded to ambient starts, plus random ambient perturbations of some of them (off the
  decoder's manifold). Each start is rolled out with ``SafetyField.rollout`` (ambient, RK4,
  twice the demo sampling step) for three mean demonstration durations around (i) a convex
  obstacle on the demos' path and (ii) a concave one (spheres on a crescent opening toward the
  incoming flow), with the tangential field off, on with a per-start geodesic guide (the
  paper's choice of side: each start's own geodesic to the target), and on without a guide
  (the library's default). Counted: obstacle entries (decoded position inside a sphere at any
  sample), starts that reach the target, and spurious attractors (stuck away from it). The
  tangential-on rows are rerun at half the step: the counts must not change.
* **Calibration.** α per obstacle and the calibrated boundary's decoded radius error, with the
  obstacle moved along the path (``move``, not recalibrated), beside the paper's single-α
  recipe on the normalised full-metric volume.
* **Timing.** One modulated query (``SafetyField.query`` on one state) of an 8-D latent skill
  (initialised model, as ``experiments/timing.py``) and of the bundled pose skill, eager and
  compiled. Target ≤ 5 ms for 8-D.

Figures: Fig. obstacle_definition and Fig. toy_example (``ncds_drake.safety_plots``).
Run: python benchmarks/bench_safety.py [--quick] [--skill models/skills/reach.skill]
(full: about 15 minutes on 2 cores; ``--quick``: a small version, written to /tmp only).
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from _common import machine, table, write_report

from ncds_drake.latent.manifold import project_to_manifold
from ncds_drake.plots import safety as sp
from ncds_drake.safety.calibration import boundary_error, boundary_points, calibrate, paper_recipe
from ncds_drake.safety.field import SafetyConfig, SafetyField
from ncds_drake.safety.guides import Guide, RowGuide, side_geodesic, start_geodesics
from ncds_drake.safety.riemann import GaussianObstacle, fit_decoder_variance
from ncds_drake.skills import ModulatedSkill
from ncds_drake.skills.plain import Skill

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results" / "safety"
SKILLS = ROOT / "models" / "skills"
REACH_TOLERANCE = 5e-3       # m: final position distance to the decoded target μ(m(x*))
HORIZON_DURATIONS = 3.0      # rollout length, in mean demonstration durations
STEP_FACTOR = 2              # rollout step, in demonstration sampling steps (4 tunnels: see the report)
STUCK_FRACTION = 0.02        # stuck: final speed below this share of the demos' median speed
QUERY_TARGET_MS = 5.0
GUIDE_WEIGHT = 100.0         # obstacle weight of the guides' geodesic metric (the fields keep w = 10)


# The scene: obstacles placed relative to the demonstrations (position entries 0..2).
def middle_demo(codes) -> int:
    """The demonstration whose middle code is nearest the median of all middle codes."""
    mids = np.array([z[len(z) // 2] for z in codes])
    return int(np.argmin(np.linalg.norm(mids - np.median(mids, axis=0), axis=1)))


def path_frame(skill, codes, frac: float):
    """(z, v, w): the middle demo's code at ``frac`` of its samples, the unit latent flow
    direction there, and its left normal (v rotated by +90°). z is interpolated half-way
    between two samples: an obstacle centred exactly on a demo sample puts ∇S = 0 on a point
    that ``SafetyField.compile`` checks by relative error, and the check then fails on
    float32 noise."""
    k = middle_demo(codes)
    i = min(int(frac * (len(codes[k]) - 1)), len(codes[k]) - 2)
    z = 0.5 * (codes[k][i] + codes[k][i + 1])
    with torch.no_grad():
        v = skill.latent.field(torch.as_tensor(z[None], dtype=skill.dtype))[0].double().numpy()
    v = v / np.linalg.norm(v)
    return z, v, np.array([-v[1], v[0]])


def position_diagonal(skill) -> float:
    x = np.concatenate(skill.dataset.positions)[:, :3]
    return float(np.linalg.norm(x.max(axis=0) - x.min(axis=0)))


def convex_obstacle(skill, codes, frac: float = 0.5, relative_radius: float = 0.06) -> GaussianObstacle:
    """One sphere centred on the decoded middle demo at ``frac``, radius a share of the
    demonstrations' position diagonal."""
    z, _, _ = path_frame(skill, codes, frac)
    return GaussianObstacle(tuple(skill.decode(z)[:3]), relative_radius * position_diagonal(skill))


def concave_obstacles(skill, codes, frac: float = 0.3, relative_arc: float = 0.1, count: int = 8,
                      spread: float = 80.0, relative_radius: float = 0.4):
    """Spheres on a crescent in the decoded manifold: with p = μ_P(z) the middle demo's position
    at ``frac``, V the decoded flow direction J_P v and W the manifold's tangent normal to it,
    the crescent is p + A(cos θ V + sin θ W), θ ∈ ±spread (A: ``relative_arc`` × the demos'
    position diagonal), its hollow facing the flow arriving at p. ``count`` sphere centres on
    it are moved onto the decoded manifold; all radii are ``relative_radius`` × A. Checked:
    the crescent, moved onto the manifold, lies inside the spheres' union (one concave
    obstacle, no gap). Returns (obstacles, z, v, w, R) with R the centres' mean latent distance
    from z (the latent size of the crescent, for the guides' initial paths)."""
    z, v, w = path_frame(skill, codes, frac)
    p = skill.decode(z)[:3]
    J = torch.autograd.functional.jacobian(lambda q: skill.vae.decode(q[None])[0, :3],
                                           torch.as_tensor(z, dtype=skill.dtype)).double().numpy()
    V = J @ v / np.linalg.norm(J @ v)
    W = J @ w - (J @ w @ V) * V
    W /= np.linalg.norm(W)
    A = relative_arc * position_diagonal(skill)

    def on_manifold(theta):
        ring = p + A * (np.cos(theta)[:, None] * V + np.sin(theta)[:, None] * W)
        z0 = z + np.linalg.lstsq(J, (ring - p).T, rcond=None)[0].T
        return project_to_manifold(skill, ring, z0)

    z_centres = on_manifold(np.radians(np.linspace(-spread, spread, count)))
    obstacles = [GaussianObstacle(tuple(c), relative_radius * A) for c in skill.decode(z_centres)[:, :3]]
    x = skill.decode(on_manifold(np.radians(np.linspace(-spread, spread, 12 * count))))[:, :3]
    if not np.all(np.min([o.distance(x) for o in obstacles], axis=0) < 0):
        raise RuntimeError("the crescent's spheres leave a gap along it: use more of them or larger ones")
    return obstacles, z, v, w, float(np.mean(np.linalg.norm(z_centres - z, axis=1)))


def convex_frame(field, k: int, z, v, w):
    """(z0, R) for a guide around obstacle k (convex): R is 1.2 × the median latent distance
    from its code to its boundary (``SafetyField`` calibration rays), z0 = z − 2Rv upstream."""
    zc, zb = boundary_points(field, field.obstacles[k], 16, 3.0)
    R = 1.2 * float(np.median(np.linalg.norm(zb - zc, axis=1)))
    return z - 2.0 * R * v, R


# Starts.
def make_starts(skill, grid: int, random: int, perturbed: int, seed: int = 0):
    """(x (N, D), kind (N,) in {"grid", "random", "perturbed"}): latent grid and uniform random
    codes in a box 1.5× the demos' latent box, decoded; then Gaussian perturbations of randomly
    chosen ones, σ_i = 3% of the demos' range of entry i (off the decoder's manifold)."""
    gen = np.random.default_rng(seed)
    lo, hi = sp.latent_box(skill, pad=0.0, scale=1.5)
    axes = [np.linspace(lo[i], hi[i], grid) for i in range(2)]
    g = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2)
    codes = np.concatenate([g, gen.uniform(lo, hi, size=(random, 2))])
    x = skill.decode(codes)
    lo_x, hi_x = skill.dataset.bounds()
    pick = gen.choice(len(x), size=perturbed, replace=perturbed > len(x))
    xp = x[pick] + gen.standard_normal((perturbed, skill.dim)) * 0.03 * (hi_x - lo_x)
    kinds = np.array(["grid"] * len(g) + ["random"] * random + ["perturbed"] * perturbed)
    return np.concatenate([x, xp]), kinds


def inside_any(obstacles, x_position: np.ndarray) -> np.ndarray:
    return np.min([o.distance(x_position) for o in obstacles], axis=0) < 0


# Rollouts and their counts.
def roll(field, x: np.ndarray, keep: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """Modulated ambient rollouts of the kept starts, padded to all N rows with copies of the
    first kept start (one batch size for the compiled field): (kept, steps + 1, D)."""
    batch = np.where(keep[:, None], x, x[np.argmax(keep)])
    return ModulatedSkill(field).rollout(batch, steps, dt=dt)[keep]


def outcome(skill, obstacles, paths: np.ndarray, dt: float, stuck_speed: float) -> dict:
    """Per start: entered (any sample's decoded position inside a sphere), clearance [m],
    final distance to μ(m(x*)) [m], reached (≤ REACH_TOLERANCE), final speed [m/s] (mean over the
    last 10% of the samples), stuck (not reached and slower than ``stuck_speed``)."""
    p = paths[..., :3]
    clearance = np.min([o.distance(p) for o in obstacles], axis=0).min(axis=1)
    target = skill.decode(skill.encode(skill.target))[:3]
    final = np.linalg.norm(p[:, -1] - target, axis=1)
    tail = max(1, paths.shape[1] // 10)
    speed = np.linalg.norm(np.diff(p[:, -tail - 1:], axis=1), axis=-1).mean(axis=1) / dt
    reached = final <= REACH_TOLERANCE
    return {"entered": clearance < 0, "clearance": clearance, "final_distance": final, "reached": reached,
            "speed": speed, "stuck": ~reached & (speed < stuck_speed)}


def summary(o: dict) -> dict:
    n = len(o["reached"])
    return {"starts": n, "entries": int(o["entered"].sum()), "min_clearance_mm": 1e3 * float(o["clearance"].min()),
            "reached": int(o["reached"].sum()), "stuck": int(o["stuck"].sum()),
            "slow": int((~o["reached"] & ~o["stuck"]).sum()),
            "worst_final_mm": 1e3 * float(o["final_distance"].max())}



def diagnose(field, off_field, code: np.ndarray, entered: bool) -> dict:
    """Why a tangential-on rollout failed, at its latent ``code`` (the first sample inside of an
    entry, the end of a stuck one): S_O, the two smallest per-sphere fields (a crease between
    two spheres when close), the flow's tangential share |f_τ|/|f| (≈ 0: the stagnation point
    where f ∥ −n), and β = (1 − λ_n) exp(−(‖G_O f‖/‖f‖)²/2w_β²) (β ≈ |f_τ|/|f| with t against
    f_τ: the tangential field cancels the flow's own sliding, a balance point). One row at a
    time (the compiled fields know batch size 1 from their check)."""
    from ncds_drake.safety.field import xi
    z = torch.as_tensor(code[None], dtype=field.skill.dtype)
    with torch.no_grad():
        S, grad = field.distance_and_gradient(z)
        f = field.skill.latent_field(z).double()
        g0, _ = off_field.modulate(z, f.to(z.dtype))
        per = np.sort(field.fields(z).numpy()[0, 1:])
    n = grad[0, 1] / grad[0, 1].norm()
    f_t = f[0] - (f[0] @ n) * n
    share = float(f_t.norm() / f[0].norm())
    ratio = float(g0[0].double().norm() / f[0].norm())
    beta = float((1 - xi(S[0, 1:2], field.config, 0.0, 1.0)) * np.exp(-ratio ** 2 / (2 * field.config.beta_width ** 2)))
    if entered:
        cause = "crease between two spheres" if len(per) > 1 and per[1] < 1.25 * per[0] else "entry"
    elif share < 0.02:
        cause = "stagnation (f ∥ −n)"
    elif abs(beta - share) < 0.25 * share:
        cause = "β balance (t against f_τ)"
    else:
        cause = "other"
    return {"S_O": float(S[0, 1]), "two_smallest_S_k": per[:2].tolist(), "tangential_share": share, "beta": beta,
            "cause": cause}

# Calibration: the per-cause α against the paper's single α.
def worst(ratios) -> float:
    """max |ratio − 1| (inf if a ray never crossed)."""
    r = np.asarray(ratios, dtype=np.float64)
    return float("inf") if np.any(~np.isfinite(r)) else float(np.abs(r - 1.0).max())


def fmt_err(e: float) -> str:
    return "no crossing" if not np.isfinite(e) else f"{100 * e:.2g} %"


# Timing of one modulated query.
def timing_case(label: str, skill, repeats: int, eager_repeats: int) -> dict:
    """ms per ``SafetyField.query`` on one state (eager; then compiled, with the parts of the
    compiled query timed alone), one obstacle on the first 3 entries near a demo sample."""
    from ncds_drake.experiments.timing import per_call_ms
    variance = skill.variance if skill.variance is not None else fit_decoder_variance(skill)
    p0 = skill.dataset.positions[0]
    x = p0[len(p0) // 3]
    span = np.concatenate(skill.dataset.positions)[:, :3]
    diag = float(np.linalg.norm(span.max(axis=0) - span.min(axis=0)))
    centre = skill.decode(skill.encode(x))[:3] + 0.02 * diag * np.array([1.0, 0.0, 0.0])
    field = SafetyField(skill, [GaussianObstacle(tuple(centre), 0.05 * diag)], variance=variance)
    calibrate(field)
    modulated = ModulatedSkill(field)
    xt = torch.as_tensor(x[None], dtype=skill.dtype)
    out = {"case": label, "D": skill.dim, "d": skill.latent_dim}
    with torch.no_grad():
        out["eager_ms"] = per_call_ms(lambda: modulated.query(xt), eager_repeats)
        out["skill_eager_ms"] = per_call_ms(lambda: skill.query(xt), eager_repeats)
    start = time.perf_counter()
    skill.compile()
    field.compile()
    out["compile_seconds"] = time.perf_counter() - start
    d = skill.latent_dim
    with torch.no_grad():
        v, _, S = modulated.query(xt)
        out["finite"] = bool(torch.isfinite(v).all()) and bool(torch.isfinite(S).all())
        out["compiled_ms"] = per_call_ms(lambda: modulated.query(xt), repeats)
        out["skill_compiled_ms"] = per_call_ms(lambda: skill.query(xt), repeats)
        inverse, push = skill.compiled
        u = inverse(xt)
        z = u[:, :d]
        fz = skill.latent_field(z)
        f_hat, _ = field.modulate(z, fz)
        u_dot = skill.chart_velocity(u, f_hat)
        out["parts_ms"] = {
            "encode Φ⁻¹(x)": per_call_ms(lambda: inverse(xt), repeats),
            "latent field f(z)": per_call_ms(lambda: skill.latent_field(z), repeats),
            "S and ∇S": per_call_ms(lambda: field.distance_and_gradient(z), repeats),
            "modulation (incl. S, ∇S)": per_call_ms(lambda: field.modulate(z, fz), repeats),
            "push-forward J_Φ u̇": per_call_ms(lambda: push(u, u_dot), repeats),
        }
    return out


def timing_skills():
    """(label, skill) of the timed cases: the 8-D case as experiments/timing.py builds it (an
    initialised model: timing depends on the architecture only), then the bundled pose skill."""
    from ncds_drake.data import load_dataset
    from ncds_drake.experiments.timing import initialised_latent_skill
    yield "lasa8d, initialised (8-D case)", initialised_latent_skill(load_dataset("lasa8d"), 2)
    if (SKILLS / "pose.skill").is_file():
        yield "pose.skill", Skill.load(SKILLS / "pose.skill")


# The report.
def write_text(name: str, title: str, body: str, quick: bool, out: Path) -> Path:
    """Full run: docs/benchmarks/NAME.md (``_common.write_report``); quick: OUT/NAME.md only."""
    if not quick:
        return write_report(name, title, body)
    import os
    import sys
    command = "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:])
    text = f"# {title}\n\nMade by `{command}` on {time.strftime('%Y-%m-%d')}.\nMachine: {machine()}.\n\n{body}\n"
    print(text)
    path = out / f"{name}.md"
    path.write_text(text)
    return path


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x



def report_body(r: dict, scenes: dict, a, out: Path) -> str:
    mm = 1e3
    st = r["starts"]
    lines = [
        f"Skill `{r['skill']}`; obstacles on its position entries (metres). Figures and every number: "
        f"`{out.relative_to(ROOT) if out.is_relative_to(ROOT) else out}/` (results.json, obstacle_definition.png, "
        f"toy_example.png). Wall time {r['wall_seconds'] / 60:.1f} min.",
        "",
        "## Starts: entries, reaching, spurious attractors",
        "",
        f"Starts: {st['total']} = a {int(round(st['grid'] ** 0.5))}×{int(round(st['grid'] ** 0.5))} latent grid and "
        f"{st['random']} uniform random codes in a box 1.5× the demos' latent box, decoded (on the decoder's "
        f"manifold), plus {st['perturbed']} of them perturbed in the ambient space (σ = 3% of each entry's demo "
        f"range: off the manifold). {st['outside_demo_latent_box']} start codes lie outside the demos' latent box, "
        f"{st['outside_data_region_S_D_below_rho']} outside the data region (S_D < ρ). Dropped, per obstacle set: "
        + "; ".join(f"{k}: {v['ambient start inside']} starts inside a sphere, {v['decoded code inside only']} more "
                    f"whose decoded code μ(m(x₀)) is inside one" for k, v in st["dropped"].items()) + ".",
        "",
        f"Rollouts: `SafetyField.rollout` (ambient, RK4 in the chart), {r['steps']} steps of {r['dt']:.4f} s "
        f"({STEP_FACTOR}× the demo sampling step) = {r['horizon_s']:.1f} s, {HORIZON_DURATIONS:g}× the mean demo "
        f"duration. **Entry**: some sample's position (the decoded ambient path's first 3 entries) is closer to a "
        f"sphere's centre than its radius. **Reached**: final position within {REACH_TOLERANCE * mm:g} mm of the "
        f"decoded target μ(m(x*)). **Stuck** (spurious attractor): not reached and the mean position speed over the "
        f"last 10% of the horizon below {r['stuck_speed_m_s'] * mm:.2g} mm/s ({100 * STUCK_FRACTION:g}% of the "
        f"demos' median speed, {r['typical_demo_speed_m_s'] * mm:.0f} mm/s); **slow**: neither reached nor stuck. "
        "Tangential field: off; on with each start's own geodesic guide (below); on without a guide (t along the "
        "flow's own tangential part, the library's default).",
        "",
    ]
    def mode(q):
        return {"off": "off", "geodesic": "on, per-start geodesic", "no guide": "on, no guide",
                "geodesic, w_β = 1": "diagnosis: on, per-start geodesic, w_β = 1"}[q["mode"]]

    rows = []
    for q in r["runs"]:
        ok = q["entries"] == 0 and q["reached"] == q["starts"] and q["stuck"] == 0
        verdict = "" if q["mode"] in ("off", "geodesic, w_β = 1") else ("met" if ok else "**missed**")
        rows.append([q["scene"], mode(q), f"{q['dt']:.4f}", q["starts"], q["entries"],
                     f"{q['min_clearance_mm']:.1f}", f"{q['reached']}/{q['starts']}", q["stuck"], q["slow"],
                     f"{q['worst_final_mm']:.1f}", f"{q['seconds']:.0f}", verdict])
    lines += [table(["obstacle", "tangential field", "dt [s]", "starts", "entries", "min clearance [mm]", "reached",
                     "stuck", "slow", "worst final [mm]", "time [s]", "targets (tangential on)"], rows), ""]
    base_dt = [q for q in r["runs"] if q["dt"] == r["dt"]]
    rows = [[q["scene"], mode(q)]
            + [f"{q['by_kind'][k]['reached']}/{q['by_kind'][k]['starts']} ({q['by_kind'][k]['stuck']}, "
               f"{q['by_kind'][k]['entries']})" for k in ("grid", "random", "perturbed")]
            + [f"{q['outside_box']['reached']}/{q['outside_box']['starts']} ({q['outside_box']['stuck']}, "
               f"{q['outside_box']['entries']})"]
            for q in base_dt]
    lines += ["By kind of start, at the base step: reached/starts (stuck, entries):", "",
              table(["obstacle", "tangential field", "grid", "random", "perturbed (off-manifold)",
                     "code outside the demos' box"], rows), ""]
    finer = [q for q in r["runs"] if q["dt"] < r["dt"]]
    if finer:
        diffs = []
        for h in finer:
            q = next(u for u in base_dt if u["scene"] == h["scene"] and u["mode"] == h["mode"])
            for key in ("entries", "reached", "stuck"):
                if h[key] != q[key]:
                    diffs.append(f"{q['scene']}, {mode(q)}: {key} {q[key]} at dt → {h[key]} at dt/2")
        lines += ["Step check (the per-start geodesic rows again at dt/2): " +
                  ("entries, reached and stuck counts are identical." if not diffs else "; ".join(diffs) + "."), ""]
    rows = [[q["scene"], mode(q), f"{q['dt']:.4f}", item["kind"], ", ".join(f"{v:.2f}" for v in item["code"]),
             "entry" if item["entered"] else ("stuck" if item["stuck"] else "slow"), f"{item['clearance_mm']:.1f}",
             ", ".join(f"{v:.2f}" for v in item["at_code"]), f"{item['S_O']:.3g}",
             ", ".join(f"{v:.3g}" for v in item["two_smallest_S_k"]), f"{item['tangential_share']:.3f}",
             f"{item['beta']:.3f}", item["cause"]]
            for q in r["runs"] if q["mode"] != "off" for item in q["failures"]]
    if rows:
        lines += ["Every failure with the tangential field on, diagnosed at its first sample inside (entries) or its end "
                  "(stuck/slow): S_O and the two smallest per-sphere fields there (close: a crease between two "
                  "spheres, where t flips across the soft minimum and the sliding state creeps along the crease "
                  "into the union), the flow's tangential share |f_τ|/|f| (≈ 0: stagnation, f ∥ −n) and β "
                  "(β ≈ |f_τ|/|f|: the tangential term, pointing against the flow's own sliding, cancels it — "
                  "β falls as soon as ‖G_O f‖ grows, so the balance is stable):", "",
                  table(["obstacle", "tangential field", "dt [s]", "start kind", "start code", "failure",
                         "min clearance [mm]", "at code", "S_O", "two smallest S_k", "|f_τ|/|f|", "β", "cause"],
                        rows), ""]
    lines += ["Obstacle sets: α and the calibrated boundary's error (max over 16 latent rays of |decoded radius/r − 1| "
              "where S_k = ρ) from `calibrate`. Per-start geodesic guides (the “on, per-start geodesic” rows): for "
              "each start, the geodesic from its code to the target's under the pullback metric with the obstacles "
              f"at weight {GUIDE_WEIGHT:g} (the fields keep w = 10, under which a geodesic may cut through an "
              "obstacle), computed for the whole batch at once with `riemann.geodesic` (12 segments), on each side "
              "of the obstacle set (forced by the initial path); kept: the shorter under the field's metric of the "
              "sides that clear every sphere. Each rollout row i then takes t towards its own geodesic's next node "
              "(`RowGuide`, `safety.Guide`'s rule per row).", ""]
    rows = []
    for name, obstacles in scenes.items():
        c = r["calibration_of_scenes"][name]
        g = r["start_guides"][name]
        rows.append([name, len(obstacles), ", ".join(sorted({f"{o.radius * mm:.1f}" for o in obstacles})),
                     ", ".join(sorted({f"{x:.4g}" for x in c["alphas"]})), f"{100 * max(c['boundary_error']):.2g} %",
                     f"{g['left']} / {g['right']} ({g['not clearing']})"])
    lines += [table(["obstacle", "spheres", "radius [mm]", "α", "boundary error",
                     "per-start guides: left / right (not clearing)"], rows), ""]
    gl, gr = r["guides"]["concave left"], r["guides"]["concave right"]
    lines += [f"The figure's guides around the concave obstacle (from the code of the crescent's centre): left "
              f"length {gl['length']:.3f}, clearance {gl['clearance_mm']:.1f} mm; right length {gr['length']:.3f}, "
              f"clearance {gr['clearance_mm']:.1f} mm.", ""]
    lines += ["Latent rollouts of the figure (toy_example.png, RK4 on ż = f̂(z) in the latent plane, the same starts "
              "in every panel: the demos' first codes and 7 codes across the concave obstacle's mouth): "
              + "; ".join(f"{t['title']}: {t['reached']}/{t['starts']} reach" for t in r["toy_example"]) + ".", ""]

    lines += ["## Calibration of α", "",
              "The convex obstacle, calibrated once at the first position, then moved (`move`) to the middle demo's "
              "decoded position at other fractions of its length, not recalibrated. Boundary error = max over 16 "
              "latent rays from the obstacle's code of |‖μ_P − o‖/r − 1| where the field crosses ρ (the code's "
              "per-cause S_o = α/(V_o/V₀ − 1), `boundary_error`). Paper recipe (appendix alpha): V̄ = V/V_max on "
              "a latent grid over the padded demo box (full metric with the obstacle, J_μ and J_σ terms), "
              "S = α/V̄ with α = ρ × the median V̄ on the true boundary, chosen at each position (“re-chosen”) or "
              "kept from the first (“fixed”); its error is measured at the first S = ρ crossing along the same "
              "rays (“no crossing”: some ray never reaches ρ within 3× the boundary's distance).", ""]
    rows = [[f"{c['fraction']:.2f}", ", ".join(f"{v:.3f}" for v in c["center"]), f"{c['alpha']:.4g}",
             fmt_err(c["boundary_error"]), f"{c['paper_alpha']:.3g}", fmt_err(c["paper_error"]),
             fmt_err(c["paper_fixed_error"])] for c in r["calibration"]]
    lines += [table(["position (demo fraction)", "centre [m]", "α (per cause)", "boundary error (per cause)",
                     "paper α (re-chosen)", "paper error (re-chosen α)", "paper error (fixed α)"], rows), ""]

    lines += ["## Time of one modulated query", "",
              "`SafetyField.query` on one state: encoding Φ⁻¹(x), the latent field, S and ∇S (autograd, J_μ by "
              "forward-mode JVPs), the modulation, the decoder's push-forward; one obstacle on the first 3 entries "
              "near a demo sample; median ms of repeated calls, one torch thread. Compiled = `skill.compile()` "
              "(Φ⁻¹, push-forward) and `field.compile()` (μ, J_μ). The parts are timed alone (compiled).", ""]
    parts = list(r["timing"][0]["parts_ms"])
    rows = []
    for t in r["timing"]:
        target = ""
        if t["D"] == 8:
            target = f"≤ {QUERY_TARGET_MS:g}: " + ("met" if t["compiled_ms"] <= QUERY_TARGET_MS else
                                                   f"**missed** ({t['compiled_ms'] / QUERY_TARGET_MS:.2f}×)")
        rows.append([t["case"], t["D"], f"{t['eager_ms']:.1f}", f"{t['compiled_ms']:.2f}", target,
                     f"{t['compile_seconds']:.0f}", f"{t['skill_eager_ms']:.1f} / {t['skill_compiled_ms']:.2f}"]
                    + [f"{t['parts_ms'][k]:.2f}" for k in parts])
    lines += [table(["case", "D", "eager [ms]", "compiled [ms]", "target [ms]", "compile [s]",
                     "plain latent query eager / compiled [ms]"] + [f"{k} [ms]" for k in parts], rows), ""]
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    default = SKILLS / "reach.skill" if (SKILLS / "reach.skill").is_file() else SKILLS / "pose.skill"
    p.add_argument("--skill", type=Path, default=default, help=f"a 2-D latent pose skill (default {default.name})")
    p.add_argument("--quick", action="store_true", help="few starts, no step check, short timing; "
                   "writes to --out only, never docs/")
    p.add_argument("--out", type=Path, default=None, help="figures and results.json (default docs/results/safety, "
                   "or /tmp/bench_safety_quick with --quick)")
    p.add_argument("--repeats", type=int, default=300, help="compiled query timing repeats")
    a = p.parse_args()
    torch.set_num_threads(1)
    for name in ("recompile_limit", "cache_size_limit"):      # one compiled graph per batch size and skill
        if hasattr(torch._dynamo.config, name):
            setattr(torch._dynamo.config, name, 64)
    out = a.out or (Path("/tmp/bench_safety_quick") if a.quick else RESULTS)
    out.mkdir(parents=True, exist_ok=True)
    wall = time.perf_counter()
    grid, n_random, n_perturbed = (4, 8, 8) if a.quick else (6, 28, 36)

    skill = Skill.load(a.skill)
    if skill.latent_dim != 2:
        raise SystemExit(f"{a.skill}: the starts and figures need a 2-D latent skill, got d = {skill.latent_dim}")
    variance = skill.variance if skill.variance is not None else fit_decoder_variance(skill)
    codes = sp.demo_codes(skill)
    durations = [float(t[-1] - t[0]) for t in skill.dataset.times]
    dt = STEP_FACTOR * skill.dataset.dt
    steps = int(round(HORIZON_DURATIONS * np.mean(durations) / dt))
    typical_speed = float(np.median([np.linalg.norm(np.diff(q[:, :3], axis=0), axis=1).sum() / d
                                     for q, d in zip(skill.dataset.positions, durations)]))
    stuck_speed = STUCK_FRACTION * typical_speed
    rho = SafetyConfig().rho
    results = {"skill": str(a.skill.relative_to(ROOT) if a.skill.is_absolute() else a.skill), "quick": a.quick,
               "steps": steps, "dt": dt, "horizon_s": steps * dt, "reach_tolerance_m": REACH_TOLERANCE,
               "stuck_speed_m_s": stuck_speed, "typical_demo_speed_m_s": typical_speed}

    # The scenes, their calibration and their geodesic guides.
    t0 = time.perf_counter()
    z_cx, v_cx, w_cx = path_frame(skill, codes, 0.5)
    scenes = {"convex": [convex_obstacle(skill, codes)]}
    scenes["concave"], z_cc, v_cc, w_cc, R_cc = concave_obstacles(skill, codes)
    base, calib = {}, {}
    for name, obstacles in scenes.items():
        base[name] = SafetyField(skill, obstacles, SafetyConfig(tangential=False), variance=variance)
        cal = calibrate(base[name])
        calib[name] = {"alphas": cal["alphas"], "boundary_error": [worst(r) for r in cal["boundary_relative_radius"]],
                       "obstacles": [{"center": o.center, "radius": o.radius} for o in obstacles]}
    z0_cx, R_cx = convex_frame(base["convex"], 0, z_cx, v_cx, w_cx)
    frames = {"convex": (z0_cx, z_cx, v_cx, w_cx, R_cx), "concave": (z_cc, z_cc, v_cc, w_cc, R_cc)}
    guides = {}                     # the figure's left and right guides around the concave obstacle
    for side, label in ((1.0, "left"), (-1.0, "right")):
        path, length, clearance = side_geodesic(base["concave"], frames["concave"][0], side, frames["concave"][1:],
                                                GUIDE_WEIGHT, iterations=60 if a.quick else 150)
        guides["concave", label] = {"path": path, "length": length, "clearance_mm": 1e3 * clearance}
    results["calibration_of_scenes"] = calib
    results["guides"] = {f"{k[0]} {k[1]}": v for k, v in guides.items()}

    def field_for(name, tangential, side=None, **config):
        f = SafetyField(skill, scenes[name], SafetyConfig(tangential=tangential, **config), variance=variance,
                        alphas=base[name].alphas)
        if side is not None:
            f.guide = Guide(guides[name, side]["path"])
        return f

    # Modes: tangential field "off"; on with a per-start "geodesic" guide (below); on with
    # "no guide" (the library's default: t along the flow's own tangential part); and, as a
    # diagnosis only, the geodesic guide with a wider β (w_β = 1 instead of the default 0.2).
    configs = [(name, mode) for name in scenes for mode in ("off", "geodesic", "no guide", "geodesic, w_β = 1")]
    fields = {(name, mode): field_for(name, mode != "off", **({"beta_width": 1.0} if "w_β" in mode else {}))
              for name, mode in configs}
    figure_fields = {"left": field_for("concave", True, "left"), "right": field_for("concave", True, "right")}
    skill.compile()                 # the latent field's fast inference path (and the chart, unused here)
    for f in [*fields.values(), *figure_fields.values()]:
        f.compile()
    results["scene_seconds"] = time.perf_counter() - t0
    print(f"scenes, guides and compilation: {results['scene_seconds']:.0f} s", flush=True)

    # Starts and rollouts.
    x, kinds = make_starts(skill, grid, n_random, n_perturbed)
    z_start = skill.encode(x)
    with torch.no_grad():
        S_D = base["convex"].guards(torch.as_tensor(z_start, dtype=torch.float32))[:, 0].numpy()
    lo, hi = sp.latent_box(skill, pad=0.0)
    in_box = np.all((z_start >= lo) & (z_start <= hi), axis=1)
    mu_start = skill.decode(z_start)[:, :3]
    keep, dropped = {}, {}
    for name, obstacles in scenes.items():
        ambient, latent = inside_any(obstacles, x[:, :3]), inside_any(obstacles, mu_start)
        keep[name] = ~(ambient | latent)
        dropped[name] = {"ambient start inside": int(ambient.sum()),
                         "decoded code inside only": int((latent & ~ambient).sum())}
    results["starts"] = {"total": len(x), "grid": int((kinds == "grid").sum()),
                         "random": int((kinds == "random").sum()), "perturbed": int((kinds == "perturbed").sum()),
                         "outside_demo_latent_box": int((~in_box).sum()),
                         "outside_data_region_S_D_below_rho": int((S_D < rho).sum()), "dropped": dropped}
    t4 = time.perf_counter()
    guide_sides = {}
    for name in scenes:            # per-start geodesic guides, padded like ``roll``'s batch
        paths, sides, clears = start_geodesics(base[name], z_start, frames[name][1:], GUIDE_WEIGHT,
                                               iterations=30 if a.quick else 80)
        rows = np.where(keep[name], np.arange(len(x)), np.argmax(keep[name]))
        for mode in ("geodesic", "geodesic, w_β = 1"):
            fields[name, mode].guide = RowGuide(paths[rows])
        guide_sides[name] = {"left": int((sides[keep[name]] > 0).sum()), "right": int((sides[keep[name]] < 0).sum()),
                             "not clearing": int((~clears[keep[name]]).sum())}
    results["start_guides"] = guide_sides
    results["start_guides_seconds"] = time.perf_counter() - t4
    print(f"per-start geodesic guides: {results['start_guides_seconds']:.0f} s", flush=True)
    runs = []
    plan = [(name, mode, 1) for name, mode in configs]
    if not a.quick:                 # the step check: the target rows again at dt/2
        plan += [(name, "geodesic", 2) for name in scenes]
    for name, mode, factor in plan:
        t1 = time.perf_counter()
        paths = roll(fields[name, mode], x, keep[name], steps * factor, dt / factor)
        o = outcome(skill, scenes[name], paths, dt / factor, stuck_speed)
        row = {"scene": name, "mode": mode,
               "dt": dt / factor, "steps": steps * factor, **summary(o), "seconds": time.perf_counter() - t1}
        kk = kinds[keep[name]]
        row["by_kind"] = {k: {"starts": int((kk == k).sum()), "reached": int(o["reached"][kk == k].sum()),
                              "entries": int(o["entered"][kk == k].sum()), "stuck": int(o["stuck"][kk == k].sum())}
                          for k in ("grid", "random", "perturbed")}
        ob = ~in_box[keep[name]]
        row["outside_box"] = {"starts": int(ob.sum()), "reached": int(o["reached"][ob].sum()),
                              "entries": int(o["entered"][ob].sum()), "stuck": int(o["stuck"][ob].sum())}
        bad = np.nonzero(o["entered"] | ~o["reached"])[0]
        row["failures"] = []
        for b in bad:
            clear = np.min([ob.distance(paths[b, :, :3]) for ob in scenes[name]], axis=0)
            code = skill.encode(paths[b, int(np.argmax(clear < 0)) if o["entered"][b] else -1])
            item = {"start": x[keep[name]][b].tolist(), "code": z_start[keep[name]][b].tolist(), "kind": str(kk[b]),
                    "entered": bool(o["entered"][b]), "stuck": bool(o["stuck"][b]),
                    "clearance_mm": 1e3 * float(o["clearance"][b]), "final_mm": 1e3 * float(o["final_distance"][b]),
                    "at_code": code.tolist()}
            if mode != "off":
                item.update(diagnose(fields[name, mode], fields[name, "off"], code, bool(o["entered"][b])))
            row["failures"].append(item)
        runs.append(row)
        print(f"{name:8s} tangential {mode:8s} dt={dt / factor:.4f}: entries {row['entries']}, reached "
              f"{row['reached']}/{row['starts']}, stuck {row['stuck']}, {row['seconds']:.0f} s", flush=True)
    results["runs"] = runs

    # Calibration: the convex obstacle moved along the path (α from the first position).
    t2 = time.perf_counter()
    cal_field = SafetyField(skill, scenes["convex"], SafetyConfig(), variance=variance)
    calibrate(cal_field)
    _, _, grid_z = sp.latent_grid(skill, 30 if a.quick else 60)
    positions = (0.5, 0.2, 0.35, 0.65)
    paper_alpha0 = None
    calibration = []
    for i, frac in enumerate(positions):
        z, _, _ = path_frame(skill, codes, frac)
        if i:
            cal_field = cal_field.moved([skill.decode(z)[:3]])
        ratios = boundary_error(cal_field, 0)
        alpha_here, paper_ratios = paper_recipe(cal_field, 0, grid_z)
        paper_alpha0 = alpha_here if i == 0 else paper_alpha0
        _, paper_fixed = paper_recipe(cal_field, 0, grid_z, alpha=paper_alpha0)
        calibration.append({"fraction": frac, "center": cal_field.obstacles[0].center, "alpha": cal_field.alphas[0],
                            "boundary_error": worst(ratios), "ratios": ratios,
                            "paper_alpha": alpha_here, "paper_error": worst(paper_ratios), "paper_ratios": paper_ratios,
                            "paper_fixed_alpha": paper_alpha0, "paper_fixed_error": worst(paper_fixed),
                            "paper_fixed_ratios": paper_fixed})
    results["calibration"] = calibration
    results["calibration_seconds"] = time.perf_counter() - t2
    print(f"calibration: {results['calibration_seconds']:.0f} s", flush=True)

    # Figures.
    t3 = time.perf_counter()
    n_fig = 30 if a.quick else 60
    sp.plot_obstacle_definition(base["convex"], out / "obstacle_definition.png", n=n_fig)
    mouth = z_cc - 0.5 * R_cc * v_cc + np.linspace(-0.6, 0.6, 7)[:, None] * R_cc * w_cc
    fig_starts = np.concatenate([np.stack([c[0] for c in codes]), mouth])
    panels = [dict(field=fields["convex", "off"], title="(a) convex obstacle, no tangential field"),
              dict(field=fields["concave", "off"], title="(b) concave obstacle, no tangential field"),
              dict(field=figure_fields["left"], title="(c) concave, left tangential field (geodesic)"),
              dict(field=figure_fields["right"], title="(d) concave, right tangential field (geodesic)")]
    for panel in panels:
        panel["starts"] = fig_starts
    sp.plot_toy_example(panels, out / "toy_example.png", n=25 if a.quick else 50,
                        steps=steps if not a.quick else max(1, steps // 4), dt=dt if not a.quick else 4 * dt,
                        batch=len(x))
    results["toy_example"] = [{"title": q["title"], "starts": len(q["reached"]), "reached": int(q["reached"].sum())}
                              for q in panels]
    results["figure_seconds"] = time.perf_counter() - t3
    print(f"figures: {results['figure_seconds']:.0f} s", flush=True)

    # Timing.
    timing = []
    for label, sk in timing_skills():
        timing.append(timing_case(label, sk, 30 if a.quick else a.repeats, 5 if a.quick else 60))
        print(f"timing {label}: eager {timing[-1]['eager_ms']:.1f} ms, compiled {timing[-1]['compiled_ms']:.2f} ms",
              flush=True)
    results["timing"] = timing
    results["wall_seconds"] = time.perf_counter() - wall
    (out / "results.json").write_text(json.dumps(jsonable(results), indent=1))
    write_text("safety", "Riemannian safety regions: avoidance, calibration, query time",
               report_body(results, scenes, a, out), a.quick, out)



if __name__ == "__main__":
    main()
