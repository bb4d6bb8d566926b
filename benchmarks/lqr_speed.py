"""Wall time of one KL-constrained LQR update (``wnepo.control.lqr_step``) against plain numpy.

One ``lqr_step`` (backward passes, forward passes and KLs of its η search) at the biped's size
(T = 400, dX = 24, dU = 6) on a random stable time-varying system, against a plain numpy
implementation written below that follows cbfinn/gps (``TrajOptLQRPython``: per-step numpy solves and
inverses, its log-space bisection of η with the non-PD bump, ``traj_distr_kl``). Both solve the same
problem with the same target ε = kl_step·T; the figures are medians of ``--repeats`` runs measured in
the same process, reported as ratios numpy / torch:

* ``ratio_step``: whole update, each with its own η search;
* ``ratio_pass``: one backward + forward + KL evaluation at a fixed η (implementation speed alone).

Usage: ``python benchmarks/lqr_speed.py [--quick] [--T 400 --dX 24 --dU 6] [--threads 1]``; the last
line printed is JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer repeats (well under a minute)")
    p.add_argument("--T", type=int, default=400)
    p.add_argument("--dX", type=int, default=24)
    p.add_argument("--dU", type=int, default=6)
    p.add_argument("--kl-step", type=float, default=0.2, help="per-step KL; the target is kl_step * T")
    p.add_argument("--repeats", type=int, default=None, help="default 3 with --quick, else 7")
    p.add_argument("--threads", type=int, default=1, help="torch and BLAS threads (small matrices: 1 is fastest)")
    p.add_argument("--num-candidates", type=int, default=1, help="eta values per batched pass in lqr_step")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


# --------------------------------------------------------------------------------------------------
# problem


def make_problem(T, dX, dU, seed):
    """A biped-sized stable time-varying system (damped coupled oscillators), a tracking cost and a
    previous controller from the LQR of a different cost, as numpy arrays."""
    import numpy as np

    rng = np.random.default_rng(seed)
    dt, nq = 0.02, dX // 2
    A = np.eye(dX)
    A[:nq, nq:] = dt * np.eye(nq)
    cpl = 0.3 * rng.standard_normal((nq, nq))
    A[nq:, :nq] = -dt * (np.diag(1 + 4 * rng.random(nq)) + 0.1 * cpl @ cpl.T)
    A[nq:, nq:] -= dt * np.diag(0.5 + rng.random(nq))
    B = np.zeros((dX, dU))
    B[nq:] = dt * rng.standard_normal((nq, dU))
    Fm = np.concatenate([A, B], 1)[None] + 1e-3 * rng.standard_normal((T, dX, dX + dU))
    fv = 1e-3 * rng.standard_normal((T, dX))
    dyn_cov = np.broadcast_to(1e-4 * np.eye(dX), (T, dX, dX)).copy()
    x0_mean, x0_cov = rng.standard_normal(dX), 1e-4 * np.eye(dX)
    target = rng.standard_normal(dX)
    C = np.broadcast_to(np.diag(np.r_[np.ones(dX), 1e-2 * np.ones(dU)]), (T, dX + dU, dX + dU)).copy()
    c = np.broadcast_to(np.r_[-target, np.zeros(dU)], (T, dX + dU)).copy()
    C_prev = np.broadcast_to(np.diag(np.r_[0.1 * np.ones(dX), np.ones(dU)]), (T, dX + dU, dX + dU)).copy()
    return dict(Fm=Fm, fv=fv, dyn_cov=dyn_cov, x0_mean=x0_mean, x0_cov=x0_cov, C=C, c=c, C_prev=C_prev)


# --------------------------------------------------------------------------------------------------
# plain numpy baseline (cbfinn/gps TrajOptLQRPython, written from its description)


class NumpyLQR:
    def __init__(self, p, dX, dU):
        self.p, self.dX, self.dU = p, dX, dU

    def backward(self, C, c, eta=None, prev=None):
        """Returns K, k, pol_covar, inv_pol_covar or None if a Q_uu is not PD."""
        import numpy as np

        p, dX, dU = self.p, self.dX, self.dU
        T = C.shape[0]
        if prev is not None:
            Cm, cv = self.augment(C, c, eta, prev)
        else:
            Cm, cv = C, c
        K, k = np.zeros((T, dU, dX)), np.zeros((T, dU))
        cov, prec = np.zeros((T, dU, dU)), np.zeros((T, dU, dU))
        Vxx, Vx = np.zeros((dX, dX)), np.zeros(dX)
        ix, iu = slice(0, dX), slice(dX, dX + dU)
        for t in range(T - 1, -1, -1):
            Qtt, Qt = Cm[t].copy(), cv[t].copy()
            if t < T - 1:
                F = p["Fm"][t]
                Qtt += F.T @ Vxx @ F
                Qt += F.T @ (Vx + Vxx @ p["fv"][t])
            Qtt = 0.5 * (Qtt + Qtt.T)
            try:
                np.linalg.cholesky(Qtt[iu, iu])
            except np.linalg.LinAlgError:
                return None
            sol = np.linalg.solve(Qtt[iu, iu], np.column_stack([Qtt[iu, ix], Qt[iu]]))
            K[t], k[t] = -sol[:, :dX], -sol[:, dX]
            prec[t] = Qtt[iu, iu]
            cov[t] = np.linalg.inv(Qtt[iu, iu])
            Vxx = Qtt[ix, ix] + Qtt[ix, iu] @ K[t]
            Vx = Qt[ix] + Qtt[ix, iu] @ k[t]
            Vxx = 0.5 * (Vxx + Vxx.T)
        return K, k, cov, prec

    def augment(self, C, c, eta, prev):
        import numpy as np

        Kp, kp, _, Pp = prev
        M = np.zeros_like(C)
        v = np.zeros_like(c)
        for t in range(C.shape[0]):
            KtP = Kp[t].T @ Pp[t]
            M[t] = np.block([[KtP @ Kp[t], -KtP], [-Pp[t] @ Kp[t], Pp[t]]])
            v[t] = np.r_[KtP @ kp[t], -Pp[t] @ kp[t]]
        return C / eta + M, c / eta + v

    def forward(self, ctrl):
        import numpy as np

        p, dX, dU = self.p, self.dX, self.dU
        K, k, cov, _ = ctrl
        T = K.shape[0]
        mu, sigma = np.zeros((T, dX + dU)), np.zeros((T, dX + dU, dX + dU))
        mu[0, :dX], sigma[0, :dX, :dX] = p["x0_mean"], p["x0_cov"]
        for t in range(T):
            sx = sigma[t, :dX, :dX]
            sigma[t, :dX, dX:] = sx @ K[t].T
            sigma[t, dX:, :dX] = K[t] @ sx
            sigma[t, dX:, dX:] = K[t] @ sx @ K[t].T + cov[t]
            mu[t, dX:] = K[t] @ mu[t, :dX] + k[t]
            if t < T - 1:
                F = p["Fm"][t]
                sigma[t + 1, :dX, :dX] = F @ sigma[t] @ F.T + p["dyn_cov"][t]
                mu[t + 1, :dX] = F @ mu[t] + p["fv"][t]
        return mu, sigma

    def kl(self, new, prev, mu, sigma):
        """cbfinn traj_distr_kl: E[log p_new − log p_prev] with quadratic forms, summed over t."""
        import numpy as np

        total = 0.0
        for t in range(mu.shape[0]):
            terms = []
            for K, k, cov, prec in (tuple(a[t] for a in new), tuple(a[t] for a in prev)):
                M = np.block([[K.T @ prec @ K, -K.T @ prec], [-prec @ K, prec]])
                v = np.r_[K.T @ prec @ k, -prec @ k]
                c0 = 0.5 * k @ prec @ k
                logdet = 2 * np.sum(np.log(np.diag(np.linalg.cholesky(cov))))
                terms.append((M, v, c0, logdet))
            (Mn, vn, cn, ln), (Mp, vp, cp, lp) = terms
            dM, dv, dc = Mp - Mn, vp - vn, cp - cn
            m, S = mu[t], sigma[t]
            kl_t = 0.5 * m @ dM @ m + m @ dv + dc + 0.5 * np.sum(S * dM) + 0.5 * (lp - ln)
            total += max(0.0, kl_t)
        return total

    def step(self, C, c, prev, eps, eta=1.0, min_eta=1e-8, max_eta=1e16, max_iter=50):
        """cbfinn's η search: bisection in log space, non-PD bump δ = 1e-4 doubling."""
        passes = 0
        for _ in range(max_iter):
            delta = 1e-4
            while True:
                new = self.backward(C, c, eta, prev)
                passes += 1
                if new is not None:
                    break
                eta, delta = eta + delta, delta * 2
                if eta >= 1e16:
                    raise ValueError("no PD solution even for very large eta")
            kl = self.kl(new, prev, *self.forward(new))
            con = kl - eps
            if abs(con) < 0.1 * eps:
                break
            if con < 0:
                max_eta = eta
                eta = max(math.sqrt(min_eta * max_eta), 0.1 * max_eta)
            else:
                min_eta = eta
                eta = min(math.sqrt(min_eta * max_eta), 10.0 * min_eta)
        return new, eta, kl, passes


# --------------------------------------------------------------------------------------------------


def interleaved_medians(fns, repeats):
    """Median wall time of each function, run in turns so that load changes hit them alike."""
    times = [[] for _ in fns]
    outs = [None] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[i] = fn()
            times[i].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times], outs


def main(argv=None):
    args = parse_args(argv)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(args.threads)
    import numpy as np
    import torch

    from wnepo.control import LinearGaussianDynamics, QuadraticCost, lqr_at_eta, lqr_backward, lqr_step

    torch.set_num_threads(args.threads)
    repeats = args.repeats or (3 if args.quick else 7)
    T, dX, dU = args.T, args.dX, args.dU
    eps = args.kl_step * T
    p = make_problem(T, dX, dU, args.seed)
    t = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in p.items()}
    dyn = LinearGaussianDynamics(t["Fm"], t["fv"], t["dyn_cov"], t["x0_mean"], t["x0_cov"])
    cost = QuadraticCost(t["C"], t["c"], torch.zeros(T, dtype=torch.float64))
    prev = lqr_backward(dyn, QuadraticCost(t["C_prev"], torch.zeros(T, dX + dU, dtype=torch.float64), cost.c0))

    ref = NumpyLQR(p, dX, dU)
    prev_np = ref.backward(p["C_prev"], np.zeros((T, dX + dU)))

    def torch_step():
        return lqr_step(dyn, cost, prev, eps, num_candidates=args.num_candidates)

    torch_step()  # warm-up
    (t_torch, t_np), (res, (new_np, eta_np, kl_np, passes_np)) = interleaved_medians(
        [torch_step, lambda: ref.step(p["C"], p["c"], prev_np, eps)], repeats
    )
    eta = float(res.eta)

    def np_pass():
        new = ref.backward(p["C"], p["c"], eta, prev_np)
        return ref.kl(new, prev_np, *ref.forward(new))

    (t_pass_torch, t_pass_np), (_, kl_np_at_eta) = interleaved_medians(
        [lambda: lqr_at_eta(dyn, cost, prev, eta), np_pass], repeats
    )
    _, kl_torch_at_eta = lqr_at_eta(dyn, cost, prev, eta)
    agree = abs(float(kl_torch_at_eta.sum()) - kl_np_at_eta) / max(kl_np_at_eta, 1e-12)

    out = {
        "T": T,
        "dX": dX,
        "dU": dU,
        "kl_target": eps,
        "threads": args.threads,
        "repeats": repeats,
        "num_candidates": args.num_candidates,
        "torch_step_s": round(t_torch, 4),
        "numpy_step_s": round(t_np, 4),
        "ratio_step": round(t_np / t_torch, 2),
        "torch_pass_s": round(t_pass_torch, 4),
        "numpy_pass_s": round(t_pass_np, 4),
        "ratio_pass": round(t_pass_np / t_pass_torch, 2),
        "torch_passes": res.passes,
        "numpy_passes": passes_np,
        "eta_torch": round(eta, 5),
        "eta_numpy": round(eta_np, 5),
        "kl_torch": round(float(res.kl), 3),
        "kl_numpy": round(kl_np, 3),
        "kl_rel_diff_same_eta": float(f"{agree:.2e}"),
    }
    print(
        f"lqr_step T={T} dX={dX} dU={dU} eps={eps:g}: torch {t_torch * 1e3:.0f} ms ({res.passes} passes), "
        f"numpy {t_np * 1e3:.0f} ms ({passes_np} passes) -> ratio {out['ratio_step']}"
    )
    print(
        f"one pass at eta={eta:.4g}: torch {t_pass_torch * 1e3:.1f} ms, numpy {t_pass_np * 1e3:.1f} ms "
        f"-> ratio {out['ratio_pass']}; KL relative difference {agree:.1e}"
    )
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
