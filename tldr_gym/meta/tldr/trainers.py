"""TLDR's meta-training: the loss over all training tasks, Adam and the L-BFGS refinement.

Adam follows the paper's Algorithm 1, jointly over the network ``theta`` and one weight vector
``w_t`` per task; the DAIML variant (``inner="least_squares"``) solves each task's ridge
regression inside the loop and differentiates through the solve. L-BFGS then refines either
jointly or by variable projection (``refine="projected"``: theta only, the ``w_t`` solved by
least squares at every evaluation).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tqdm.auto import tqdm

from tldr_gym.meta.tldr.config import TLDRConfig
from tldr_gym.meta.tldr.network import FeatureNetwork

#: L-BFGS runs in chunks of this many iterations (the callback runs between chunks); the chunking
#: is fixed so a run with a callback trains the same model as one without
LBFGS_CHUNK = 250

#: ``report(step, W, project)``: the learner records the current model and runs its callback
Report = Callable[[int, torch.Tensor, bool], None]


class Trainer:
    """The training set of one :meth:`TLDR.meta_train` call and the optimisers over it.

    ``X`` (T, N, d), ``Y`` (T, N, m) and the mask ``M`` (T, N) are in the training dtype, ``Y``
    not scaled; the network's normalisation must be set. The training curve is appended to
    ``history`` (relative MSE: the MSE over ``output_scale**2``).
    """

    def __init__(
        self,
        net: FeatureNetwork,
        config: TLDRConfig,
        X: torch.Tensor,
        Y: torch.Tensor,
        M: torch.Tensor,
        history: list[dict[str, float]],
    ):
        self.net, self.config = net, config
        self.X, self.Y, self.M = X, Y, M
        self.history = history
        self.output_scale = net.output_scale
        self.head_decay = 0.0
        """L2 penalty on the network's head (the auto-rank phase)"""
        self._prepare()

    def _prepare(self) -> None:
        """The training set in the layout of the training loop: standardised inputs as (d, T N)
        columns (skinny matrix products are about 3x faster features-major), targets over
        ``output_scale`` as (m, T, N), and the mask's weights (None when every row is real). The
        loop then runs the bare network, with no per-step normalisation, scaling, masking or
        transposes."""
        X, Y, M, net = self.X, self.Y, self.M, self.net
        with torch.no_grad():
            self.Xt = ((X - net.input_mean) / net.input_std).reshape(-1, X.shape[-1]).T.contiguous()
            self.Yn = (Y / self.output_scale).contiguous()
            self.Ynt = self.Yn.permute(2, 0, 1).contiguous()
            self.Mwt = None if bool(torch.all(M == 1)) else (M / (M.sum() * net.n_outputs))[None].contiguous()
            self.row_weights = None
            if self.config.balance_outputs:
                ms = ((self.Ynt**2) * M[None]).sum((1, 2)) / M.sum()
                self.row_weights = (ms.mean() / ms.clamp_min(1e-12 * ms.mean()))[:, None, None]

    def task_weights(
        self, V: torch.Tensor, bias: torch.Tensor | None, Y: torch.Tensor, M: torch.Tensor
    ) -> torch.Tensor:
        """Per-task ridge least squares on features V (T, N, m, r): the DAIML inner solve."""
        T, N, m, r = V.shape
        Phi = (V * M[..., None, None]).reshape(T, N * m, r)
        target = Y if bias is None else Y - bias
        t = (target * M[..., None]).reshape(T, N * m, 1)
        G = Phi.transpose(1, 2) @ Phi
        lam = self.config.inner_ridge * torch.diagonal(G, dim1=1, dim2=2).mean(-1).clamp_min(1e-30)
        G = G + (lam[:, None, None] + 1e-12) * torch.eye(r, dtype=G.dtype)
        return torch.linalg.solve(G, Phi.transpose(1, 2) @ t)[..., 0]

    def loss(
        self, W: torch.Tensor, wd: float, project: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The training objective, the plain MSE (units of y squared) and the task weights used
        (W itself, or the least-squares weights with ``project`` or the DAIML variant)."""
        net, cfg = self.net, self.config
        Mwt, row_weights = self.Mwt, self.row_weights
        T, N = self.X.shape[0], self.X.shape[1]
        m, r, c = net.n_outputs, net.rank, net.n_columns()
        cols = net.columns_t(self.Xt).reshape(m, c, T, N)  # V / output_scale
        V = cols[:, :r]  # (m, r, T, N)
        bias = cols[:, r] if cfg.affine else None  # (m, T, N)
        if project or cfg.inner == "least_squares":
            # scale-free: the same w_t as for V itself
            W = self.task_weights(
                V.permute(2, 3, 0, 1), None if bias is None else bias.permute(1, 2, 0), self.Yn, self.M
            )
        pred = (V * W.T[None, :, :, None]).sum(1)  # (m, T, N)
        if bias is not None:
            pred = pred + bias
        resid2 = (self.Ynt - pred) ** 2

        def mean_over_rows(a: torch.Tensor) -> torch.Tensor:
            return a.mean() if Mwt is None else (a * Mwt).sum()

        mse = mean_over_rows(resid2)  # relative MSE
        sq = mse * self.output_scale**2
        loss = mse if row_weights is None else mean_over_rows(resid2 * row_weights)
        if wd > 0 and cfg.inner == "adam" and not project:
            loss = loss + wd * (W**2).sum(-1).mean()
        if self.head_decay > 0:
            # with the L2 on W, the L2 on the head balances the factorisation V(x) W^T: the sum
            # of both penalties is minimised by a low-rank product (a nuclear-norm penalty)
            loss = loss + self.head_decay * net.head_square_norm()
        return loss, sq, W

    def fit_head(self, sweeps: int, step: int) -> torch.Tensor:
        """Fit the last layer in closed form, the hidden layers fixed; returns the task weights.

        The columns are linear in the last layer (:meth:`FeatureNetwork.head_design`), so each
        task's least-squares coefficients on the design are fitted alone, reduced to the best
        rank-r subspace by an SVD (whitened by the design's mean Gram matrix, so it is the
        predictions' subspace), then refined by ``sweeps`` sweeps of alternating least squares
        (the last layer for all tasks at once, then every task's weights), in float64. The
        last-layer problem is a bilinear, badly conditioned one that Adam and L-BFGS solve
        slowly; this solves it to round-off. The per-output weights of ``balance_outputs`` and
        the mask apply; the affine bias column is left as it is (``affine`` is refused). The
        fit's relative MSE is logged at ``step``.
        """
        net = self.net
        f64 = torch.float64
        T, N = self.X.shape[0], self.X.shape[1]
        m, r = net.n_outputs, net.rank
        with torch.no_grad():
            Phi = net.head_design(self.Xt)
            P = Phi.shape[0]
            Phi = Phi.reshape(P, T, N)
            Y = self.Yn.to(f64)  # (T, N, m)
            if self.Mwt is not None:
                mask = self.M.to(f64)
                Phi, Y = Phi * mask[None], Y * mask[..., None]
            out_scale = torch.ones(m, dtype=f64)
            if self.row_weights is not None:
                out_scale = self.row_weights[:, 0, 0].to(f64).sqrt()
            Y = Y * out_scale
            G_t = torch.einsum("ptn,qtn->tpq", Phi, Phi)
            g_t = torch.einsum("ptn,tni->tpi", Phi, Y)
            G = G_t.mean(0)
            eye = torch.eye(P, dtype=f64)
            lam = 1e-10 * float(torch.trace(G)) / P + 1e-300
            beta = torch.linalg.solve(G_t + lam * eye, g_t)  # (T, P, m)
            Lc = torch.linalg.cholesky(G + lam * eye)
            Z = torch.einsum("pq,tpi->tqi", Lc, beta).reshape(T, P * m)  # Lc^T beta: the predictions' metric
            _, _, Vh = torch.linalg.svd(Z, full_matrices=False)
            k = min(r, Vh.shape[0])
            basis = Vh[:k].reshape(k, P, m).permute(1, 0, 2).reshape(P, k * m)
            A = torch.zeros(P, r, m, dtype=f64)
            A[:, :k] = torch.linalg.solve_triangular(Lc.T, basis, upper=True).reshape(P, k, m)

            def task_weights(A: torch.Tensor) -> torch.Tensor:
                V = torch.einsum("ptn,pci->tnic", Phi, A).reshape(T, N * m, r)
                Gv = V.transpose(1, 2) @ V
                ridge = 1e-12 * torch.diagonal(Gv, dim1=1, dim2=2).mean(-1).clamp_min(1e-300)
                Gv = Gv + ridge[:, None, None] * torch.eye(r, dtype=f64)
                return torch.linalg.solve(Gv, V.transpose(1, 2) @ Y.reshape(T, N * m, 1))[..., 0]

            W = task_weights(A)
            for _ in range(sweeps):
                normal = torch.einsum("tc,td,tpq->cpdq", W, W, G_t).reshape(r * P, r * P)
                rhs = torch.einsum("tc,tpi->cpi", W, g_t).reshape(r * P, m)
                normal.diagonal().add_(1e-13 * float(torch.trace(normal)) / (r * P) + 1e-300)
                chol, info = torch.linalg.cholesky_ex(normal)
                if int(info) != 0:
                    break  # not positive definite in floating point: keep the last sweep's layer
                A = torch.cholesky_solve(rhs, chol).reshape(r, P, m).permute(1, 0, 2)
                W = task_weights(A)
            net.set_head((A / out_scale).permute(0, 2, 1))
            W = W.to(self.X.dtype)
            _, sq, _ = self.loss(W, 0.0)
        self._log(step, sq)
        return W

    def _log(self, step: int, sq: torch.Tensor) -> float:
        mse = float(sq) / self.output_scale**2
        self.history.append({"step": step, "relative_mse": mse})
        return mse

    def adam(
        self,
        W: torch.Tensor,
        steps: int,
        wd: float,
        progress: bool,
        report: Report | None,
        callback_every: int,
        offset: int,
    ) -> torch.Tensor:
        """``steps`` Adam steps with an exponentially decaying learning rate; returns W."""
        cfg, params = self.config, self.net.params
        W = W.clone().requires_grad_(cfg.inner == "adam")
        for p in params.values():
            p.requires_grad_(True)
        opt_params = list(params.values()) + ([W] if cfg.inner == "adam" else [])
        opt = torch.optim.Adam(opt_params, lr=cfg.lr, fused=True)
        gamma = cfg.final_lr_ratio ** (1.0 / max(steps, 1))
        group = opt.param_groups[0]
        bar = tqdm(range(steps), desc=f"tldr meta-train (r={self.net.rank})", disable=not progress, leave=False)
        for i in bar:
            opt.zero_grad(set_to_none=True)
            loss, sq, _ = self.loss(W, wd)
            loss.backward()
            opt.step()
            group["lr"] = cfg.lr * gamma ** (i + 1)  # exponential decay, as ExponentialLR
            if (i + 1) % 100 == 0 or i == steps - 1:
                mse = self._log(offset + i + 1, sq.detach())
                if progress:
                    bar.set_postfix(rel_mse=f"{mse:.2e}")
            if report is not None and (i + 1) % callback_every == 0 and i < steps - 1:
                report(offset + i + 1, W, False)
        for p in params.values():
            p.requires_grad_(False)
        return W.detach()

    def lbfgs(self, W: torch.Tensor, progress: bool, report: Report | None, offset: int) -> torch.Tensor:
        """Full-batch L-BFGS (strong Wolfe line search) from the Adam solution, in chunks of
        ``LBFGS_CHUNK`` iterations; ``report`` runs after every chunk but the last.

        With ``refine="projected"`` (variable projection) L-BFGS moves theta only and every
        evaluation solves the task weights by least squares on the current features: the
        separable problem's reduced objective, much better conditioned than the joint one.
        """
        cfg, params = self.config, self.net.params
        project = cfg.refine == "projected"
        W = W.clone().requires_grad_(cfg.inner == "adam" and not project)
        for p in params.values():
            p.requires_grad_(True)
        opt = torch.optim.LBFGS(
            list(params.values()) + ([W] if W.requires_grad else []),
            lr=1.0,
            max_iter=LBFGS_CHUNK,
            history_size=cfg.lbfgs_history,
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-12,
            tolerance_change=1e-16,
        )
        scale = 1.0
        if cfg.lbfgs_normalize:
            with torch.no_grad():
                start, _, _ = self.loss(W, cfg.weight_decay, project=project)
            scale = 1.0 / max(float(start), 1e-300)

        def closure():
            opt.zero_grad(set_to_none=True)
            loss, _, _ = self.loss(W, cfg.weight_decay, project=project)
            if scale != 1.0:
                loss = loss * scale
            loss.backward()
            return loss

        if progress:
            print(f"tldr: {cfg.lbfgs_steps} L-BFGS iterations ({cfg.refine})", flush=True)
        done = 0
        while done < cfg.lbfgs_steps:
            n = min(LBFGS_CHUNK, cfg.lbfgs_steps - done)
            opt.param_groups[0]["max_iter"] = n
            opt.param_groups[0]["max_eval"] = n * 5 // 4
            opt.step(closure)
            done += n
            if done < cfg.lbfgs_steps:
                with torch.no_grad():
                    _, sq, _ = self.loss(W, 0.0, project=project)
                self._log(offset + done, sq)
                if report is not None:
                    report(offset + done, W, project)
        for p in params.values():
            p.requires_grad_(False)
        with torch.no_grad():
            _, sq, _ = self.loss(W, 0.0, project=project)
        self._log(offset + cfg.lbfgs_steps, sq)
        return W.detach()
