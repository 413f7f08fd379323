"""The one training configuration, shared by the CLI, the REST API and the UI.

Every hyper-parameter of the agent is a documented, range-checked field here;
the defaults follow the well-known DDPG+HER settings (Andrychowicz et al. 2017)
and the paper's Sections IV and V. The API validates request bodies with this
model, so an invalid value is rejected with the field's name before anything
is queued, and the UI builds its form from ``TrainConfig.model_json_schema()``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, JsonValue, ValidationInfo, field_validator

Task = Literal[
    "reach",
    "push",
    "slide",
    "pick_and_place",
    "reach_2d",
    "reach_obstacle",
    "reach_obstacle_2d",
]
Critic = Literal["nn", "mc_dropout", "ensemble", "concrete_dropout", "svi"]
GoalSelection = Literal["argmax", "proportional", "uniform"]
RecordMode = Literal["off", "evaluations", "all"]
LearnerMasks = Literal["network", "row"]

TASKS: tuple[str, ...] = get_args(Task)
CRITICS: tuple[str, ...] = get_args(Critic)
GOAL_SELECTIONS: tuple[str, ...] = get_args(GoalSelection)

#: Critics that give a predictive variance (needed by argmax/proportional).
UNCERTAIN_CRITICS = frozenset({"mc_dropout", "ensemble", "concrete_dropout", "svi"})
#: Critics whose TD error can carry the UCB term of eq. 11 (paper IV-B: only
#: dropout critics, whose sigma is defined per network pass during training).
UCB_CRITICS = frozenset({"mc_dropout", "concrete_dropout"})
PLANAR_TASKS = frozenset({"reach_2d", "reach_obstacle_2d"})
OBSTACLE_TASKS = frozenset({"reach_obstacle", "reach_obstacle_2d"})

MAX_GRID = 128

#: Critics with dropout masks (concrete_dropout learns its rates).
DROPOUT_CRITICS = frozenset({"mc_dropout", "concrete_dropout"})
#: Critics that draw more than one network per prediction (passes, samples or members).
SAMPLED_CRITICS = frozenset({"mc_dropout", "concrete_dropout", "svi"})


@dataclass(frozen=True)
class FieldGroup:
    """A section of the run form: its id (a field's ``x-group``), title and description."""

    id: str
    title: str
    desc: str = ""
    open: bool = True


#: The form's sections in order (``x-groups`` of the JSON schema); every field names one.
FIELD_GROUPS: tuple[FieldGroup, ...] = (
    FieldGroup("run", "What to train"),
    FieldGroup(
        "bayes",
        "Bayesian critics",
        "MC Dropout (eqs. 5–7), Deep Ensemble (eqs. 8–9), Concrete Dropout, SVI, "
        "UCB term (eq. 11).",
    ),
    FieldGroup(
        "sampling",
        "Uncertainty-based sampling",
        "Paper IV-A: candidate goals scored by the critic's predictive σ.",
    ),
    FieldGroup("eval", "Evaluation, grids, checkpoints, recording"),
    FieldGroup("networks", "Networks", open=False),
    FieldGroup("ddpg", "DDPG + HER", open=False),
    FieldGroup("safety", "Safety (obstacle tasks)", "Paper IV-B, reward of eq. 10.", open=False),
    FieldGroup("system", "System", open=False),
)


def _ui(
    group: str, *, critics: frozenset[str] | None = None, tasks: frozenset[str] | None = None
) -> dict[str, JsonValue]:
    """A field's form metadata in its JSON schema: its section, and the critics or tasks it
    applies to (``x-critics``, ``x-tasks``, in declaration order; absent = all)."""
    extra: dict[str, JsonValue] = {"x-group": group}
    if critics is not None:
        extra["x-critics"] = [c for c in CRITICS if c in critics]
    if tasks is not None:
        extra["x-tasks"] = [t for t in TASKS if t in tasks]
    return extra


class TrainConfig(BaseModel):
    """A complete, validated description of one training run."""

    model_config = ConfigDict(
        extra="forbid",
        validate_assignment=True,
        json_schema_extra={
            "x-groups": [asdict(g) for g in FIELD_GROUPS],
            # the sets the UI's views branch on (contract.js), in declaration order
            "x-task-sets": {
                "planar": [t for t in TASKS if t in PLANAR_TASKS],
                "obstacle": [t for t in TASKS if t in OBSTACLE_TASKS],
            },
            "x-critic-sets": {"uncertain": [c for c in CRITICS if c in UNCERTAIN_CRITICS]},
        },
    )

    # --- what to train -------------------------------------------------
    task: Task = Field(
        "reach",
        description="Environment: Fetch*-v4 tasks or the paper's variants.",
        json_schema_extra=_ui("run"),
    )
    critic: Critic = Field(
        "nn",
        description="Critic network: plain MLP or a Bayesian approximation.",
        json_schema_extra=_ui("run"),
    )
    seed: int = Field(
        0,
        ge=0,
        le=2**31 - 1,
        description="Seed of every random generator.",
        json_schema_extra=_ui("run"),
    )
    steps: int = Field(
        10_000,
        gt=0,
        le=50_000_000,
        description="Training budget in env steps.",
        json_schema_extra=_ui("run"),
    )

    # --- networks ----------------------------------------------------------
    hidden: int = Field(
        256,
        ge=8,
        le=2048,
        description="Units per hidden layer (actor and critic).",
        json_schema_extra=_ui("networks"),
    )
    layers: int = Field(
        3,
        ge=1,
        le=8,
        description="Hidden layers (actor and critic).",
        json_schema_extra=_ui("networks"),
    )
    lr_actor: float = Field(
        1e-3,
        gt=0,
        le=1.0,
        description="Adam learning rate of the actor.",
        json_schema_extra=_ui("networks"),
    )
    lr_critic: float = Field(
        1e-3,
        gt=0,
        le=1.0,
        description="Adam learning rate of the critic.",
        json_schema_extra=_ui("networks"),
    )

    # --- Bayesian critics --------------------------------------------------
    dropout: float = Field(
        0.1,
        gt=0,
        lt=1,
        description="MC Dropout rate p (paper sweeps 0.05-0.5); initial rate for concrete_dropout.",
        json_schema_extra=_ui("bayes", critics=DROPOUT_CRITICS),
    )
    input_dropout: bool = Field(
        False,
        description="Also drop the critic's inputs (normalised observation, goal, action). "
        "Off by default: dropped goal coordinates slow learning (docs/benchmarks_train.md).",
        json_schema_extra=_ui("bayes", critics=DROPOUT_CRITICS),
    )
    mc_samples: int = Field(
        10,
        ge=2,
        le=100,
        description="N stochastic passes (dropout) or sampled networks (svi) for the "
        "predictive mean/variance (eqs. 5, 6).",
        json_schema_extra=_ui("bayes", critics=SAMPLED_CRITICS),
    )
    target_samples: int = Field(
        1,
        ge=1,
        le=100,
        description="Passes of the target critic averaged for the TD target's MC mean (eq. 7); "
        "one pass is an unbiased estimate of that mean.",
        json_schema_extra=_ui("bayes", critics=SAMPLED_CRITICS),
    )
    ensemble_size: int = Field(
        5,
        ge=2,
        le=32,
        description="M members of the Deep Ensemble (eqs. 8, 9).",
        json_schema_extra=_ui("bayes", critics=frozenset({"ensemble"})),
    )
    concrete_weight_reg: float = Field(
        1e-6,
        ge=0,
        le=1.0,
        description="Concrete Dropout weight regulariser (l^2 / tau N).",
        json_schema_extra=_ui("bayes", critics=frozenset({"concrete_dropout"})),
    )
    concrete_dropout_reg: float = Field(
        1e-5,
        ge=0,
        le=1.0,
        description="Concrete Dropout entropy regulariser (2 / tau N).",
        json_schema_extra=_ui("bayes", critics=frozenset({"concrete_dropout"})),
    )
    actor_q: Literal["sample", "mean"] = Field(
        "sample",
        description="Q the actor maximises: 'sample' = one sampled dropout network or one "
        "random ensemble member per update (an unbiased estimate of the predictive mean's "
        "gradient at 1/N or 1/M of the cost); 'mean' = the mean over mc_samples sampled "
        "networks or all M members.",
        json_schema_extra=_ui("bayes", critics=UNCERTAIN_CRITICS),
    )
    learner_masks: LearnerMasks = Field(
        "network",
        description="Dropout masks of the learner's target and actor passes: 'network' = one "
        "sampled network per update shared by the batch's rows (eqs. 5/6 read literally, "
        "fewer random draws); 'row' = a mask per row, as a dropout layer draws it, so the "
        "noise of the TD targets and of the actor's gradient averages over the batch. Each "
        "row's expectation is the same either way.",
        json_schema_extra=_ui("bayes", critics=DROPOUT_CRITICS),
    )
    ucb_rho: float = Field(
        0.0,
        ge=0,
        le=100.0,
        description="rho of eq. 11: adds rho * sigma to the critic's estimate in the TD error.",
        json_schema_extra=_ui("bayes", critics=UCB_CRITICS),
    )

    # --- uncertainty-based sampling (paper IV-A) ---------------------------
    goal_selection: GoalSelection = Field(
        None,  # resolved by _resolve_goal_selection
        validate_default=True,
        description="How the exploration goal is picked from the candidates: highest variance "
        "(paper), in proportion to sigma, or uniform. Default: argmax, uniform for the nn critic.",
        json_schema_extra=_ui("sampling", critics=UNCERTAIN_CRITICS),
    )
    n_candidates: int = Field(
        1000,
        ge=1,
        le=100_000,
        description="Candidate goals scored at each episode's reset.",
        json_schema_extra=_ui("sampling"),
    )

    # --- DDPG + HER ----------------------------------------------------------
    batch_size: int = Field(
        256,
        ge=1,
        le=8192,
        description="Transitions per gradient step.",
        json_schema_extra=_ui("ddpg"),
    )
    buffer_size: int = Field(
        1_000_000,
        ge=1000,
        le=10_000_000,
        description="Replay capacity in transitions.",
        json_schema_extra=_ui("ddpg"),
    )
    gamma: float = Field(
        0.98,
        gt=0,
        lt=1,
        description="Discount (1 - 1/T for T = 50).",
        json_schema_extra=_ui("ddpg"),
    )
    tau: float = Field(
        0.05,
        gt=0,
        le=1,
        description="Polyak rate of the target networks.",
        json_schema_extra=_ui("ddpg"),
    )
    action_l2: float = Field(
        1.0,
        ge=0,
        le=100,
        description="L2 penalty on the actor's pre-scaled actions.",
        json_schema_extra=_ui("ddpg"),
    )
    noise_eps: float = Field(
        0.2,
        ge=0,
        le=1,
        description="Std of the Gaussian action noise (fraction of max action).",
        json_schema_extra=_ui("ddpg"),
    )
    random_eps: float = Field(
        0.3,
        ge=0,
        le=1,
        description="Probability of a uniformly random action.",
        json_schema_extra=_ui("ddpg"),
    )
    her_k: int = Field(
        4,
        ge=0,
        le=16,
        description="HER 'future' strategy: relabelled goals per real one.",
        json_schema_extra=_ui("ddpg"),
    )
    clip_obs: float = Field(
        200.0,
        gt=0,
        le=1e6,
        description="Raw observations are clipped to +-clip_obs.",
        json_schema_extra=_ui("ddpg"),
    )
    norm_clip: float = Field(
        5.0,
        gt=0,
        le=1e3,
        description="Normalised observations and goals are clipped to +-norm_clip.",
        json_schema_extra=_ui("ddpg"),
    )
    episodes_per_cycle: int = Field(
        2,
        ge=1,
        le=100,
        description="Episodes collected before each update burst.",
        json_schema_extra=_ui("ddpg"),
    )
    updates_per_cycle: int = Field(
        40,
        ge=0,
        le=10_000,
        description="Gradient steps after each cycle.",
        json_schema_extra=_ui("ddpg"),
    )

    # --- evaluation, grids, checkpoints -------------------------------------
    eval_every: int = Field(
        10,
        ge=1,
        le=100_000,
        description="Training episodes between evaluation epochs.",
        json_schema_extra=_ui("eval"),
    )
    eval_episodes: int = Field(
        10,
        ge=1,
        le=1000,
        description="Test episodes per evaluation epoch (uniform goals).",
        json_schema_extra=_ui("eval"),
    )
    grid_size: int = Field(
        32,
        ge=2,
        le=MAX_GRID,
        description="Cells per side of the uncertainty grid.",
        json_schema_extra=_ui("eval"),
    )
    grid_every: int = Field(
        10,
        ge=0,
        le=100_000,
        description="Episodes between grids on 3-D tasks (2-D tasks: every episode); 0 = never.",
        json_schema_extra=_ui("eval"),
    )
    checkpoint_every: int = Field(
        50,
        ge=1,
        le=1_000_000,
        description="Episodes between resumable checkpoints.",
        json_schema_extra=_ui("eval"),
    )

    # --- safety (paper IV-B, eq. 10) ---------------------------------------
    alpha1: float = Field(
        1.0,
        ge=0,
        le=100,
        description="Penalty for being farther than delta from the target.",
        json_schema_extra=_ui("safety", tasks=OBSTACLE_TASKS),
    )
    alpha2: float = Field(
        1.0,
        ge=0,
        le=100,
        description="Penalty for any contact force with the obstacle.",
        json_schema_extra=_ui("safety", tasks=OBSTACLE_TASKS),
    )
    delta: float = Field(
        0.05,
        gt=0,
        le=1,
        description="Success distance threshold in metres.",
        json_schema_extra=_ui("safety"),
    )
    obstacle_pos: tuple[float, float, float] = Field(
        (1.30, 0.82, 0.48),
        description="Obstacle centre in world coordinates (metres).",
        json_schema_extra=_ui("safety", tasks=OBSTACLE_TASKS),
    )
    obstacle_size: tuple[float, float, float] = Field(
        (0.03, 0.03, 0.08),
        description="Obstacle half-extents (metres).",
        json_schema_extra=_ui("safety", tasks=OBSTACLE_TASKS),
    )
    planar_height: float | None = Field(
        None,
        ge=0.3,
        le=1.0,
        description="z of the plane for 2-D tasks; default the initial gripper height.",
        json_schema_extra=_ui("safety", tasks=PLANAR_TASKS),
    )

    record: RecordMode = Field(
        None,  # resolved by _resolve_record
        validate_default=True,
        description="Rerun recording (recording.rrd): 'all' = every training and evaluation "
        "episode in 3-D with its candidate goals and grids, 'evaluations' = evaluation episodes "
        "and metrics only, 'off'. Default: all on the 2-D and obstacle tasks, else evaluations.",
        json_schema_extra=_ui("eval"),
    )

    torch_threads: int = Field(
        1,
        ge=1,
        le=64,
        description="Threads torch may use for the learner.",
        json_schema_extra=_ui("system"),
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto",
        description="Where the learner's networks and updates run: 'cuda' = the worker's first "
        "GPU, 'auto' = CUDA where the worker has one, else the CPU. The collector always runs "
        "on the CPU; the random draws are the same on either (worker/core/device.py).",
        json_schema_extra=_ui("system"),
    )
    learner_precision: Literal["auto", "float32", "bfloat16"] = Field(
        "auto",
        description="Arithmetic of the update's hidden-layer GEMMs: 'bfloat16' runs them on "
        "the learner device's bfloat16 units with float32 parameters, first and output layers, "
        "losses and all inference; 'auto' = bfloat16 where the device multiplies bfloat16 "
        "natively (CPU: AMX or AVX512-BF16; GPU: bf16 support), else float32 "
        "(worker/core/precision.py).",
        json_schema_extra=_ui("system"),
    )
    pipeline: bool = Field(
        True,
        description="Collect the next episodes while the learner updates (both cores); the "
        "rollouts then use the policy from before the current update burst. Deterministic "
        "either way.",
        json_schema_extra=_ui("system"),
    )

    @field_validator("ucb_rho")
    @classmethod
    def _ucb_needs_dropout(cls, rho: float, info: ValidationInfo) -> float:
        critic = info.data.get("critic")
        if rho > 0 and critic is not None and critic not in UCB_CRITICS:
            raise ValueError(
                f"eq. 11 applies to mc_dropout and concrete_dropout only, not to critic '{critic}'"
            )
        return rho

    @field_validator("learner_masks")
    @classmethod
    def _masks_need_dropout(cls, masks: str, info: ValidationInfo) -> str:
        critic = info.data.get("critic")
        if masks != "network" and critic is not None and critic not in DROPOUT_CRITICS:
            raise ValueError(f"per-row masks need a dropout critic, not critic '{critic}'")
        return masks

    @field_validator("goal_selection", mode="before")
    @classmethod
    def _resolve_goal_selection(cls, rule: str | None, info: ValidationInfo) -> str:
        critic = info.data.get("critic")
        if rule is None:
            # The nn critic has no variance, so its natural default is uniform.
            return "uniform" if critic not in UNCERTAIN_CRITICS else "argmax"
        if critic is not None and critic not in UNCERTAIN_CRITICS and rule != "uniform":
            raise ValueError(
                f"'{rule}' needs a predictive variance; critic '{critic}' supports only 'uniform'"
            )
        return rule

    @field_validator("record", mode="before")
    @classmethod
    def _resolve_record(cls, mode: str | None, info: ValidationInfo) -> str:
        if mode is not None:
            return mode
        task = info.data.get("task")
        # The long 3-D tasks have thousands of episodes: record only their evaluations.
        return "all" if task in PLANAR_TASKS | OBSTACLE_TASKS else "evaluations"

    @property
    def planar(self) -> bool:
        return self.task in PLANAR_TASKS

    @property
    def has_obstacle(self) -> bool:
        return self.task in OBSTACLE_TASKS
