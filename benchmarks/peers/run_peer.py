#!/usr/bin/env python3
"""Train one peer method with its authors' model and settings; evaluate it under our protocol.

    run_peer.py --method ef|elcd --repo DIR --data SHAPE.npz --out RESULT.npz [--epochs N] [--seed 0]

DIR is the authors' git checkout (a bare mirror is exported once with ``git archive`` to
/tmp/peers/src/<method>-<commit>) or an already exported source tree. Their modules are
imported from there at run time (``sys.path`` insert); none of their code lives in this
project. Run it with a throwaway venv that has torch, numpy, scipy, matplotlib, einops and
nflows==0.14 (ELCD's pinned flow library; their own ``manifold_flow`` copy is what runs).

Euclideanizing Flows (Rana et al. 2020, main.py + euclideanizing_flows/train_utils.py)
  model: ``NaturalGradientDescentVelNet(BijectionNet(num_blocks=10, num_hidden=200,
  sigma=0.45, coupling_network_type='rffn'), grad_potential_fcn=F.normalize, scale_vel=True,
  is_diffeomorphism=True, eps=1e-12, origin=goal)``; their ``train()`` with Adam(lr=1e-4,
  weight_decay=1e-10), nn.SmoothL1Loss, full batch, clip_gradient=True,
  clip_value_grad=0.1 (norm clipping), loss_clip=1e3, stop_threshold=250; the best-loss
  model is kept. Data as in their data_utils.py: target-centred positions scaled per axis
  into [-0.5, 0.5] (scaling = 1/(max-min), translation = -min/(max-min) - 0.5); velocities
  times the same per-axis scaling; the goal is the normalised target (= translation).
  Differences: default 1000 epochs instead of 5000 (--epochs); our demonstrations
  (project preprocessing, velocities as recorded) instead of their downsampled,
  Savitzky-Golay-smoothed, finite-differenced ones; seeded; progress every ~10% of
  training. Their ``train()`` keeps ``copy.deepcopy(model)``, whose ``vel_scalar`` lambda
  still calls the *live* model's speed network (deepcopy shares functions), so the in-memory
  "best" model mixes the best taskmap with the last-epoch speed net. We rebuild the model
  and load the best model's state_dict, which is what their ``load_learner_model`` path
  does, so the best model is evaluated whole.

ELCD (Jaffe et al. 2024, lasa_demo.ipynb + utils.get_model_from_config)
  model: ``get_model_from_config({"type": "ELCD", "flow_steps": 2, "latent_dim": D,
  "hidden_dim": 16}, D, x_eq)``; the notebook's loop: Adam(lr=1e-3), nn.MSELoss,
  100 epochs, batch_size 100, shuffled, final model kept. Data as their data.py
  (NormalisedTrajData, subtract_mean=False): positions and velocities divided by the
  per-axis std (torch.std, unbiased) of all positions; x_eq = the normalised end point,
  here the normalised target. Positions are target-centred first (std is shift-invariant;
  their LASA targets are ~0 already), so x_eq = 0. Differences: ALL demos of the shape
  (notebook: num_demos=3), the std over all of them; our preprocessing instead of their
  ``start=15`` cut; demos of unequal length are pooled point-wise (their tensor needs equal
  lengths); seeded; progress every ~10% of training.

Evaluation (both; everything returned in our units: mm, mm/s, s)
  field(x) = model((x - target) * scale + shift) / scale, per axis (chain rule through the
  normalisation). Rollouts, grid and long curves: our fixed-step RK4 (4 stages), vectorised
  over starts, in float64 (the model rebuilt under float64 with the trained weights; its
  agreement with the float32 model is recorded). Eigenvalues: largest eigenvalue of the
  symmetric part of d field/dx by autograd, NaN where not finite. query_ms: median of 500
  single-state calls of their forward after 50 warm-up calls, torch.set_num_threads(1), on
  the float32 model as trained (query_ms_float64 also stored). Both models differentiate
  inside their forward (Jacobians of the flow by autograd), so under torch.no_grad they
  raise; the query is then timed with grad enabled and the settings say so.
  Training and rollouts use --threads torch threads (default 1: on a loaded 2-core machine
  these small-tensor models ran several times faster on one thread than on two).
"""

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import time
import warnings

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")     # ELCD's utils.py imports pyplot
warnings.filterwarnings("ignore", message=".*triangular_solve is deprecated.*")
warnings.filterwarnings("ignore", message="To copy construct from a tensor")
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

MARKER = {"ef": "euclideanizing_flows/flows.py", "elcd": "models/elcd.py"}


def log(msg):
    print(f"[run_peer] {msg}", flush=True)


def resolve_repo(method, repo):
    """Source tree to import from, and the commit when DIR is a git checkout."""
    repo = os.path.abspath(repo)
    is_git = os.path.exists(os.path.join(repo, ".git")) or (
        os.path.isfile(os.path.join(repo, "HEAD")) and os.path.isdir(os.path.join(repo, "objects")))
    commit = None
    if is_git:
        commit = subprocess.run(["git", "-C", repo, "rev-parse", "HEAD"], capture_output=True,
                                text=True, check=True).stdout.strip()
    if os.path.exists(os.path.join(repo, MARKER[method])):
        return repo, commit
    if commit is None:
        sys.exit(f"{repo}: neither a source tree with {MARKER[method]} nor a git checkout")
    src = f"/tmp/peers/src/{method}-{commit[:12]}"
    if not os.path.exists(os.path.join(src, MARKER[method])):
        os.makedirs(src, exist_ok=True)
        tar = subprocess.run(["git", "-C", repo, "archive", commit], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", src], input=tar, check=True)
    return src, commit


# ---------------------------------------------------------------- the two peers
def ef_build(flows, dim, origin):
    with contextlib.redirect_stdout(io.StringIO()):      # they print one line per coupling net
        taskmap = flows.BijectionNet(num_dims=dim, num_blocks=10, num_hidden=200, s_act=None, t_act=None,
                                     sigma=0.45, coupling_network_type="rffn")
        return flows.NaturalGradientDescentVelNet(
            taskmap_fcn=taskmap, grad_potential_fcn=lambda y: F.normalize(y),
            origin=torch.as_tensor(origin, dtype=torch.get_default_dtype()).reshape(1, -1),
            scale_vel=True, is_diffeomorphism=True, n_dim_x=dim, n_dim_y=dim, eps=1e-12, device="cpu")


def ef_setup(src, x, target):
    sys.path.insert(0, src)
    from euclideanizing_flows import flows
    c = x - target
    lo, hi = c.min(axis=0), c.max(axis=0)
    scale, shift = 1.0 / (hi - lo), -lo / (hi - lo) - 0.5
    build = lambda: ef_build(flows, x.shape[1], shift)   # noqa: E731 (goal = normalised target)
    settings = {
        "model": "NaturalGradientDescentVelNet(BijectionNet(rffn))", "coupling_network_type": "rffn",
        "num_blocks": 10, "num_hidden": 200, "sigma": 0.45, "grad_potential_fcn": "F.normalize",
        "scale_vel": True, "is_diffeomorphism": True, "eps": 1e-12, "origin": "normalised target",
        "optimizer": "Adam", "lr": 1e-4, "weight_decay": 1e-10, "loss": "nn.SmoothL1Loss",
        "batch": "full", "clip_gradient": True, "clip_value_grad": 0.1, "loss_clip": 1e3,
        "stop_threshold": 250, "kept": "best training loss (rebuilt from its state_dict)",
        "normalisation": "x_n = (x - target) * scaling + translation per axis, scaling = 1/(max-min), "
                         "translation = -min/(max-min) - 0.5 of target-centred positions (into [-0.5, 0.5]); "
                         "v_n = v * scaling",
    }
    return build, scale, shift, settings


def ef_train(model, xn, vn, epochs):
    from euclideanizing_flows.train_utils import train

    class CountingSmoothL1(nn.SmoothL1Loss):     # their train() does not say how many epochs it ran
        calls = 0

        def forward(self, pred, target):
            self.calls += 1
            return super().forward(pred, target)

    loss_fn = CountingSmoothL1()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-10)
    data = torch.utils.data.TensorDataset(torch.as_tensor(xn, dtype=torch.float32),
                                          torch.as_tensor(vn, dtype=torch.float32))
    model.train()
    best, best_loss = train(model, loss_fn, opt, data, epochs, batch_size=len(xn), stop_threshold=250,
                            clip_gradient=True, clip_value_grad=0.1, loss_clip=1e3, log_freq=max(1, epochs // 10))
    return best.state_dict(), {"epochs_run": loss_fn.calls, "best_train_loss": float(best_loss)}


def elcd_setup(src, x, target):
    sys.path.insert(0, src)
    import utils as elcd_utils  # their utils.py (get_model_from_config)

    dim = x.shape[1]
    scale = 1.0 / (x - target).std(axis=0, ddof=1)
    shift = np.zeros(dim)
    cfg = {"type": "ELCD", "flow_steps": 2, "latent_dim": dim, "hidden_dim": 16}

    def build():
        with contextlib.redirect_stdout(io.StringIO()):  # they print the equilibrium
            return elcd_utils.get_model_from_config(cfg, data_dim=dim,
                                                    x_eq=torch.zeros(1, dim, dtype=torch.get_default_dtype()))
    settings = {
        "model_config": cfg, "x_eq": "normalised target (0)", "optimizer": "Adam", "lr": 1e-3,
        "loss": "nn.MSELoss", "batch_size": 100, "shuffle": True, "kept": "final model",
        "num_demos": "all demos of the shape (notebook: 3)",
        "normalisation": "x_n = (x - target) / std, v_n = v / std, std per axis (unbiased) over all positions "
                         "of all demos (their NormalisedTrajData, subtract_mean=False)",
    }
    return build, scale, shift, settings


def elcd_train(model, xn, vn, epochs):
    data = torch.utils.data.TensorDataset(torch.as_tensor(xn, dtype=torch.float32),
                                          torch.as_tensor(vn, dtype=torch.float32))
    loader = torch.utils.data.DataLoader(data, batch_size=100, shuffle=True)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    criterion = nn.MSELoss()
    every, t0 = max(1, epochs // 10), time.time()
    for epoch in range(1, epochs + 1):
        total = 0.0
        for xb, yb in loader:
            opt.zero_grad()
            loss = criterion(model(xb), yb)
            loss.backward()
            opt.step()
            total += loss.item()
        if epoch % every == 0 or epoch == epochs:
            log(f"epoch {epoch}/{epochs}: summed batch loss {total:.6g}, {time.time() - t0:.1f} s")
    return model.state_dict(), {"epochs_run": epochs, "final_summed_loss": total}


# ---------------------------------------------------------------- evaluation in our units
def field_in_mm(model, target, scale, shift, dtype):
    t, s, b = (torch.as_tensor(a, dtype=dtype) for a in (target, scale, shift))
    return lambda x: model((x - t) * s + b) / s


def rk4(f, x0, dt, n_points):
    """Fixed-step RK4 from x0 (B, D); dt a scalar or (B, 1). Returns (B, n_points, D), start included."""
    out = torch.empty((n_points,) + tuple(x0.shape), dtype=x0.dtype)
    x = out[0] = x0
    for k in range(1, n_points):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = (x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)).detach()   # their forward builds a graph
        out[k] = x
    return out.transpose(0, 1)


def max_sym_eig(f, points, dtype, chunk=2000):
    eigs = []
    for c in torch.split(torch.as_tensor(points, dtype=dtype), chunk):
        x = c.clone().requires_grad_(True)
        y = f(x)
        D = x.shape[1]
        J = torch.stack([torch.autograd.grad(y[:, k].sum(), x, retain_graph=k < D - 1)[0] for k in range(D)], 1)
        S = 0.5 * (J + J.transpose(1, 2)).detach()
        e = torch.full((len(c),), float("nan"), dtype=dtype)
        ok = torch.isfinite(S).all(dim=2).all(dim=1)
        if ok.any():
            e[ok] = torch.linalg.eigvalsh(S[ok])[:, -1]
        eigs.append(e)
    e = torch.cat(eigs).numpy().astype(np.float64)
    e[~np.isfinite(e)] = np.nan
    return e


def time_query(model, state, dtype, n=500, warm=50):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    x = torch.as_tensor(state, dtype=dtype).reshape(1, -1)
    try:
        with torch.no_grad():
            model(x)
        ctx, mode = torch.no_grad, "torch.no_grad"
    except RuntimeError:
        ctx, mode = torch.enable_grad, "grad enabled (their forward differentiates internally; no_grad raises)"
    times = []
    with ctx():
        for i in range(warm + n):
            t = time.perf_counter()
            model(x)
            if i >= warm:
                times.append(time.perf_counter() - t)
    torch.set_num_threads(threads)
    return float(np.median(times) * 1e3), mode


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", choices=["ef", "elcd"], required=True)
    ap.add_argument("--repo", required=True, help="authors' git checkout or exported source tree")
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--epochs", type=int, default=None, help="default: ef 1000, elcd 100")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads for training and rollouts (default 1; the query always uses 1)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    epochs = a.epochs or {"ef": 1000, "elcd": 100}[a.method]
    torch.manual_seed(a.seed)
    np.random.seed(a.seed)
    src, commit = resolve_repo(a.method, a.repo)

    d = np.load(a.data)
    x, v, target = d["positions"], d["velocities"], d["target"]
    lengths = d["lengths"].astype(int)
    setup, train = {"ef": (ef_setup, ef_train), "elcd": (elcd_setup, elcd_train)}[a.method]
    build, scale, shift, settings = setup(src, x, target)
    xn, vn = (x - target) * scale + shift, v * scale
    log(f"{a.method}: {len(lengths)} demos, {len(x)} points, {epochs} epochs, source {src}")

    torch.set_default_dtype(torch.float32)
    model = build()
    t0 = time.time()
    state, info = train(model, xn, vn, epochs)
    train_seconds = time.time() - t0
    log(f"trained in {train_seconds:.1f} s ({info['epochs_run']} epochs)")

    m32 = build()                                  # the kept weights, in a fresh model
    m32.load_state_dict(state)
    m32.eval()
    query_ms, query_mode = time_query(m32, xn[0], torch.float32)
    probe = torch.as_tensor(xn[:: max(1, len(xn) // 50)], dtype=torch.float32)
    v32 = m32(probe).detach().numpy().astype(np.float64)

    try:                                           # float64 copy: their code makes tensors in the default dtype
        torch.set_default_dtype(torch.float64)
        model = build()
        model.load_state_dict(state)
        model.eval()
        gap = float(np.abs(model(probe.double()).detach().numpy() - v32).max())
        dtype = torch.float64
    except Exception as exc:                       # noqa: BLE001 (fall back to the model as trained)
        log(f"float64 copy failed ({exc!r}); evaluating in float32")
        torch.set_default_dtype(torch.float32)
        model, gap, dtype = m32, None, torch.float32
    query_ms64, _ = time_query(model, xn[0], dtype)
    log(f"query {query_ms:.3f} ms (float32), {query_ms64:.3f} ms ({dtype}); float32/64 gap {gap}")

    f = field_in_mm(model, target, scale, shift, dtype)
    t0 = time.time()
    starts = np.cumsum(np.r_[0, lengths[:-1]])
    dt_demo = torch.as_tensor(d["dt_demo"], dtype=dtype).reshape(-1, 1)
    demo_curves = rk4(f, torch.as_tensor(x[starts], dtype=dtype), dt_demo, int(lengths.max())).numpy()
    rollouts = np.concatenate([demo_curves[i, :n] for i, n in enumerate(lengths)])
    grid_steps, converge_steps = int(d["grid_steps"]), int(d["converge_steps"])
    curves = rk4(f, torch.as_tensor(d["grid_starts"], dtype=dtype), float(d["dt"]),
                 max(grid_steps, converge_steps + 1)).numpy()      # same starts and step: one integration
    log(f"rollouts and grid curves in {time.time() - t0:.1f} s")
    t0 = time.time()
    eig50, eig200 = (max_sym_eig(f, d[k], dtype) for k in ("audit50", "audit200"))
    log(f"audits in {time.time() - t0:.1f} s")

    settings.update({
        "method": a.method, "source": src, "commit": commit, "seed": a.seed, "epochs_requested": epochs,
        **info, "train_points": int(len(x)), "n_demos": int(len(lengths)), "data": os.path.abspath(a.data),
        "scale": scale.tolist(), "shift": shift.tolist(), "target_mm": np.asarray(target).tolist(),
        "velocity_in_mm_per_s": "v_model / scale per axis", "eval_dtype": str(dtype),
        "float32_float64_max_gap_model_units": gap, "integrator": "fixed-step RK4 (ours), torch",
        "query": f"median of 500 single-state forward calls after 50 warm-up, 1 thread, float32, {query_mode}",
        "torch": torch.__version__, "threads": a.threads,
    })
    np.savez(a.out, rollouts=rollouts, grid_curves=curves[:, :grid_steps], long_curves=curves[:, :converge_steps + 1],
             audit50_eig=eig50, audit200_eig=eig200, query_ms=np.float64(query_ms),
             query_ms_float64=np.float64(query_ms64), train_seconds=np.float64(train_seconds),
             epochs=np.int64(info["epochs_run"]), settings=json.dumps(settings))
    log(f"wrote {a.out}")


if __name__ == "__main__":
    main()
