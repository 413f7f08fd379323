"""The paper's Fig. 2 (Section III) as a request: the Moon data and the six models compared.

One model, written once: ``ugarl bnn moons`` builds it from its options, the API validates
``POST /api/bnn/moons`` bodies with it, and the learning core
(:mod:`worker.core.bnn.moons`) runs it. The caps keep one run within seconds on one core
(the whole grid in <= 30 s, docs/bnn.md): KBNN learns one data point at a time and the GP
scales with the cube of the training points.
"""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field

#: Panels (a)-(f) of Fig. 2, in the paper's order.
MoonModel = Literal["gp", "mc_dropout", "concrete_dropout", "ensemble", "svi", "kbnn"]
MOON_MODELS: tuple[MoonModel, ...] = get_args(MoonModel)
MOON_LABELS = {
    "gp": "Gaussian Process",
    "mc_dropout": "MC Dropout",
    "concrete_dropout": "Concrete Dropout",
    "ensemble": "Deep Ensemble",
    "svi": "SVI",
    "kbnn": "KBNN",
}
#: Upper bounds of the cost-driving parameters (a request above them is refused by name).
MAX_MOON_SAMPLES = 1000
MAX_MOON_GRID = 100
#: A grid point is "far from the data" when every training point is farther than this.
FAR_DISTANCE = 0.5


class MoonsConfig(BaseModel):
    """One Fig. 2 comparison: data, the shared architecture and each model's budget."""

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(0, ge=0, le=2**31 - 1, description="Seed of the data and every model.")
    n_samples: int = Field(
        500,
        ge=20,
        le=MAX_MOON_SAMPLES,
        description="Points drawn by sklearn's make_moons (training and held-out together).",
    )
    noise: float = Field(0.1, ge=0.0, le=1.0, description="make_moons' Gaussian noise std.")
    test_fraction: float = Field(
        0.3, gt=0.0, lt=1.0, description="Share of the points held out for the accuracy."
    )
    hidden: int = Field(32, ge=4, le=128, description="Units per hidden layer (every BNN).")
    layers: int = Field(2, ge=1, le=4, description="Hidden ReLU layers (every BNN).")
    grid: int = Field(60, ge=10, le=MAX_MOON_GRID, description="Cells per side of the drawn grid.")
    samples: int = Field(
        100, ge=2, le=500, description="Sampled networks / passes for the predictive moments."
    )
    steps: int = Field(
        1000, ge=10, le=5000, description="Full-batch Adam steps of the gradient-trained BNNs."
    )
    kbnn_epochs: int = Field(3, ge=1, le=10, description="KBNN's passes over the data (paper: 3).")
    models: list[MoonModel] = Field(
        default_factory=lambda: list(MOON_MODELS), description="Which panels to train."
    )
