"""The paper's Fig. 2: a GP and five BNNs of the same architecture on the "Moon" data.

Data: scikit-learn's ``make_moons`` (paper ref. [22]), split into training and held-out
points. Models (panels (a)-(f)), each a binary classifier p(y = 1 | x) with
``cfg.layers`` hidden ReLU layers of ``cfg.hidden`` units and a logit output:

(a) ``gp``: scikit-learn's ``GaussianProcessClassifier`` (Laplace approximation), the
    baseline; RBF kernel with a fitted length scale and the latent amplitude fixed at 1
    (``GP_AMPLITUDE``): on separable data the marginal likelihood keeps growing with the
    amplitude (fitted: 39^2 on seed 0, after 10-25 s of optimisation instead of 1-2 s);
(b) ``mc_dropout``, (c) ``concrete_dropout``, (d) ``ensemble``, (e) ``svi``: the very
    critic classes of the RL agent (:mod:`worker.core.critics`) with a 2-D input, trained on
    the binary cross-entropy by full-batch Adam (plus each one's regulariser:
    Concrete Dropout's, the ELBO's KL / N);
(f) ``kbnn``: :class:`worker.core.bnn.kbnn.KBNN`, sigmoid output, ``kbnn_epochs`` online
    passes (paper: three), no gradient.

What is drawn and measured, on a regular grid around the data:

* decision boundary: the predictive mean of p(y = 1 | x);
* uncertainty: the predictive standard deviation of the latent logit f (p = sigmoid(f)):
  over the sampled networks (passes, members) of the sampling BNNs, the GP's latent
  posterior std (Laplace), KBNN's moment-matched output pre-activation std. It is the
  classifier's analogue of the critic's sigma of Q (eqs. 6, 9: the spread of the network's
  output) and one quantity on one colour scale for all six panels (the std of p itself
  saturates: a ReLU network's logits grow with the distance from the data, so p is 0 or 1
  there for every sampled network, whatever their spread; its AUROC is kept as ``auroc_p``);
* held-out accuracy (p > 0.5), training time (wall ``time.perf_counter`` and the thread's
  CPU time, which excludes waiting for a busy machine's cores), and the uncertainty
  AUROC: grid points farther than ``FAR_DISTANCE`` from every training point (positives)
  against the training points (negatives), scored by that standard deviation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.datasets import make_moons
from sklearn.gaussian_process import GaussianProcessClassifier
from sklearn.gaussian_process.kernels import RBF, ConstantKernel
from sklearn.metrics import roc_auc_score

from worker.contract.bnn import FAR_DISTANCE, MOON_LABELS, MoonsConfig
from worker.core.bnn.kbnn import KBNN
from worker.core.bnn.moments import activation_moments
from worker.core.critics import (
    ConcreteDropoutCritic,
    Critic,
    EnsembleCritic,
    MCDropoutCritic,
    SVICritic,
)

#: Adam's learning rate of the gradient-trained BNNs (full batch).
LR = 1e-2
#: MC Dropout's rate, and Concrete Dropout's initial rate.
DROPOUT = 0.1
#: SVI's prior std on every weight.
SVI_PRIOR_SIGMA = 1.0
#: Deep Ensemble members.
MEMBERS = 5
#: KBNN's observation noise variance R on the 0/1 labels: of 0.01-0.1, 0.01 held out the
#: most (>= 0.987 on seeds 0-4; docs/bnn.md).
KBNN_NOISE = 0.01
#: The GP's latent prior variance (fixed: see the module docstring).
GP_AMPLITUDE = 1.0
#: Margin of the drawn grid around the data's bounding box.
MARGIN = 1.5

Progress = Callable[[dict[str, Any]], None]


def moons_data(cfg: MoonsConfig) -> dict[str, np.ndarray]:
    """``make_moons(n_samples, noise, random_state=seed)`` split by a seeded permutation."""
    x, y = make_moons(n_samples=cfg.n_samples, noise=cfg.noise, random_state=cfg.seed)
    order = np.random.default_rng(cfg.seed).permutation(len(x))
    n_test = max(1, round(cfg.test_fraction * len(x)))
    test, train = order[:n_test], order[n_test:]
    return {"x": x[train], "y": y[train], "x_test": x[test], "y_test": y[test]}


def grid_points(x: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ``size x size`` grid over the data's bounding box plus ``MARGIN``: xs, ys, points."""
    lo, hi = x.min(0) - MARGIN, x.max(0) + MARGIN
    xs, ys = np.linspace(lo[0], hi[0], size), np.linspace(lo[1], hi[1], size)
    gx, gy = np.meshgrid(xs, ys)  # row i = ys[i]
    return xs, ys, np.stack([gx.ravel(), gy.ravel()], 1)


def far_mask(points: np.ndarray, x_train: np.ndarray, distance: float = FAR_DISTANCE) -> np.ndarray:
    """Points whose nearest training point is farther than ``distance``."""
    d2 = ((points[:, None, :] - x_train[None, :, :]) ** 2).sum(-1)
    return d2.min(1) > distance**2


def uncertainty_auroc(std_far: np.ndarray, std_train: np.ndarray) -> float | None:
    """AUROC of the std separating far grid points (1) from the training points (0)."""
    if len(std_far) == 0 or len(std_train) == 0:
        return None
    labels = np.r_[np.ones(len(std_far)), np.zeros(len(std_train))]
    return float(roc_auc_score(labels, np.r_[std_far, std_train]))


# --- the models ------------------------------------------------------------------


class Model:
    """A fitted classifier: predictive mean of p(y = 1 | x) and std of its logit, ``[B]``
    each, for points ``[B, 2]``."""

    def fit(self, x: np.ndarray, y: np.ndarray, progress: Callable[[float], None]) -> None:
        raise NotImplementedError

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def p_std(self, x: np.ndarray) -> np.ndarray:
        """The predictive std of p itself (the CSV's ``auroc_p``; see the module docstring)."""
        raise NotImplementedError


class GPModel(Model):
    def __init__(self, cfg: MoonsConfig) -> None:
        kernel = ConstantKernel(GP_AMPLITUDE, "fixed") * RBF(length_scale=1.0)
        self.gp = GaussianProcessClassifier(kernel=kernel, random_state=cfg.seed)

    def fit(self, x: np.ndarray, y: np.ndarray, progress: Callable[[float], None]) -> None:
        self.gp.fit(x, y)

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, var_f = self.gp.latent_mean_and_variance(x)
        return self.gp.predict_proba(x)[:, 1], np.sqrt(var_f)

    def p_std(self, x: np.ndarray) -> np.ndarray:
        mean_f, var_f = self.gp.latent_mean_and_variance(x)
        f64 = torch.float64
        _, var, _ = activation_moments(
            torch.as_tensor(mean_f, dtype=f64), torch.as_tensor(var_f, dtype=f64), "sigmoid"
        )
        return var.sqrt().numpy()


class TorchModel(Model):
    """A critic network of the RL agent as a classifier: its output is the logit."""

    def __init__(self, net: Critic, cfg: MoonsConfig) -> None:
        self.net = net
        self.cfg = cfg
        self.generator = torch.Generator().manual_seed(cfg.seed)

    def fit(self, x: np.ndarray, y: np.ndarray, progress: Callable[[float], None]) -> None:
        xt = torch.as_tensor(x, dtype=torch.float32)
        yt = torch.as_tensor(y, dtype=torch.float32)
        opt = torch.optim.Adam(self.net.parameters(), lr=LR)
        every = max(1, self.cfg.steps // 10)
        for step in range(self.cfg.steps):
            logits = self.net(xt, 1, generator=self.generator)  # [1, B]; ensemble [M, B]
            bce = F.binary_cross_entropy_with_logits(logits, yt.expand_as(logits), reduction="none")
            # Ensemble: the sum of the members' losses trains each member on its own loss.
            loss = bce.mean(-1).sum() + self.net.regularisation()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if (step + 1) % every == 0:
                progress((step + 1) / self.cfg.steps)

    @torch.inference_mode()
    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xt = torch.as_tensor(x, dtype=torch.float32)
        logits = self.net(xt, self.cfg.samples, generator=self.generator).double()
        return torch.sigmoid(logits).mean(0).numpy(), logits.std(0, correction=0).numpy()

    @torch.inference_mode()
    def p_std(self, x: np.ndarray) -> np.ndarray:
        xt = torch.as_tensor(x, dtype=torch.float32)
        logits = self.net(xt, self.cfg.samples, generator=self.generator).double()
        return torch.sigmoid(logits).std(0, correction=0).numpy()


class KBNNModel(Model):
    def __init__(self, cfg: MoonsConfig) -> None:
        self.cfg = cfg
        self.generator = torch.Generator().manual_seed(cfg.seed)
        dims = [2] + [cfg.hidden] * cfg.layers + [1]
        self.kbnn = KBNN(dims, "relu", "sigmoid", noise=KBNN_NOISE, generator=self.generator)

    def fit(self, x: np.ndarray, y: np.ndarray, progress: Callable[[float], None]) -> None:
        done = [0]

        def epoch() -> None:
            done[0] += 1
            progress(done[0] / self.cfg.kbnn_epochs)

        self.kbnn.fit(
            torch.as_tensor(x),
            torch.as_tensor(y, dtype=torch.float64),
            self.cfg.kbnn_epochs,
            self.generator,
            epoch,
        )

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, _, _, var_logit = self.kbnn.predict_latent(torch.as_tensor(x))
        return mean[:, 0].numpy(), var_logit[:, 0].sqrt().numpy()

    def p_std(self, x: np.ndarray) -> np.ndarray:
        return self.kbnn.predict(torch.as_tensor(x))[1][:, 0].sqrt().numpy()


def make_model(name: str, cfg: MoonsConfig, n_train: int) -> Model:
    """Panel ``name``'s model; every network has the same architecture."""
    torch.manual_seed(cfg.seed)  # network initialisation, the same for every run
    h, n = cfg.hidden, cfg.layers
    if name == "gp":
        return GPModel(cfg)
    if name == "kbnn":
        return KBNNModel(cfg)
    if name == "mc_dropout":
        net: Critic = MCDropoutCritic(2, h, n, DROPOUT, cfg.samples, input_dropout=False)
    elif name == "concrete_dropout":
        # Gal, Hron, Kendall's regularisers per data point: l^2 / N (l = 1e-2) and 2 / N.
        net = ConcreteDropoutCritic(
            2,
            h,
            n,
            DROPOUT,
            cfg.samples,
            weight_reg=1e-4 / n_train,
            dropout_reg=2.0 / n_train,
            input_dropout=False,
        )
    elif name == "ensemble":
        net = EnsembleCritic(2, h, n, MEMBERS)
    elif name == "svi":
        # Prior N(0, 1) (Blundell et al., bayesian-torch's default): the critic's
        # 1/sqrt(fan_in) prior held out 0.85-0.89 here (docs/bnn.md), too tight for N = 350.
        net = SVICritic(2, h, n, cfg.samples, n_data=n_train, prior_sigma=SVI_PRIOR_SIGMA)
    else:
        raise ValueError(f"unknown model {name!r}")
    return TorchModel(net, cfg)


def run_moons(cfg: MoonsConfig, on_progress: Progress | None = None) -> dict[str, Any]:
    """Train every model of ``cfg.models`` on the Moon data; the figure's numbers as JSON.

    ``on_progress`` gets ``{"model", "index", "total", "fraction", "done": False}`` while a
    model trains and ``{..., "done": True, "seconds", "accuracy", "auroc"}`` when it is done.
    """
    data = moons_data(cfg)
    xs, ys, points = grid_points(np.r_[data["x"], data["x_test"]], cfg.grid)
    far = far_mask(points, data["x"])
    panels: list[dict[str, Any]] = []
    total = len(cfg.models)
    for index, name in enumerate(cfg.models):

        def progress(fraction: float, name: str = name, index: int = index) -> None:
            if on_progress is not None:
                on_progress(
                    {
                        "model": name,
                        "index": index,
                        "total": total,
                        "fraction": fraction,
                        "done": False,
                    }
                )

        model = make_model(name, cfg, len(data["x"]))
        progress(0.0)
        t0, c0 = time.perf_counter(), time.thread_time()
        model.fit(data["x"], data["y"], progress)
        seconds, cpu_seconds = time.perf_counter() - t0, time.thread_time() - c0
        p_test, _ = model.predict(data["x_test"])
        _, std_train = model.predict(data["x"])
        mean, std = model.predict(points)
        accuracy = float(((p_test > 0.5) == (data["y_test"] == 1)).mean())
        panel = {
            "model": name,
            "label": MOON_LABELS[name],
            "seconds": seconds,
            "cpu_seconds": cpu_seconds,
            "accuracy": accuracy,
            "auroc": uncertainty_auroc(std[far], std_train),
            "auroc_p": uncertainty_auroc(model.p_std(points)[far], model.p_std(data["x"])),
            "std_far": float(std[far].mean()) if far.any() else None,
            "std_train": float(std_train.mean()),
            "mean": mean.reshape(cfg.grid, cfg.grid),
            "std": std.reshape(cfg.grid, cfg.grid),
        }
        panels.append(panel)
        if on_progress is not None:
            on_progress(
                {
                    "model": name,
                    "index": index,
                    "total": total,
                    "fraction": 1.0,
                    "done": True,
                    **{k: panel[k] for k in ("seconds", "accuracy", "auroc")},
                }
            )
    std_max = max((float(p["std"].max()) for p in panels), default=0.0)
    std_min = min((float(p["std"].min()) for p in panels), default=0.0)
    return {
        "config": cfg.model_dump(),
        "xs": xs.tolist(),
        "ys": ys.tolist(),
        "far_distance": FAR_DISTANCE,
        "far_points": int(far.sum()),
        "train": {"x": data["x"].tolist(), "y": data["y"].tolist()},
        "test": {"x": data["x_test"].tolist(), "y": data["y_test"].tolist()},
        "std_min": std_min,
        "std_max": std_max,
        "total_seconds": sum(p["seconds"] for p in panels),
        "panels": [
            {**p, "mean": p["mean"].round(5).tolist(), "std": p["std"].round(5).tolist()}
            for p in panels
        ],
    }
