"""What the RL stages are told: the reward coefficients (:class:`RewardConfig`), the
specialist's architecture and learner (:class:`SpecialistConfig`) and the refinement rounds
(:class:`RefineConfig`), each recorded in the manifests they produce. Plain data, importable
without torch or lerobot (the command line takes its defaults from here)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class RewardConfig:
    """The coefficients of eq. reward; ``gamma`` is per command (a chunk of l commands is
    discounted by gamma^l)."""

    eta: float = 1.0  # outcome
    rho: float = 0.0  # time, per second
    beta: float = 0.5  # risk
    alpha: float = 1.0  # progress potential
    gamma: float = 0.99
    # > 0: the oracle dense reward (.oracle) in place of the evaluator's terms: the outcome
    # plus this coefficient times the simulator's own shaped reward (a benchmark condition)
    oracle: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SpecialistConfig:
    """The actor (lerobot's Gaussian actor over a chunk of ``horizon`` commands), its BC fit
    and the learner of :mod:`.learner` on the frozen BC encoder's features."""

    horizon: int = 8
    action_dim: int = 4
    state_dim: int = 4
    image_size: int = 48  # the encoder's input (48 px: a third of 64 px's learner step on a CPU)
    hidden: tuple[int, ...] = (256, 256)
    critics: int = 2  # the critic ensemble's members (E)
    target_critics: int = 2  # the random subset of the target (RLPD; all of E = 2: TD3)
    # the Bellman target never below the decision's own Monte-Carlo return (MCAC)
    mc_bound: bool = False
    utd: int = 4  # critic updates per actor update (SERL's critic:actor ratio)
    batch: int = 256
    learning_rate: float = 3e-4
    tau: float = 0.005  # Polyak rate of the target critics
    warmup_updates: int = 2_000  # critic updates before the first actor update
    bc_steps: int = 10_000  # 2 000 imitate far worse (benchmarks/bc_probe.py)
    bc_batch: int = 64
    # the actor's objective: "td3bc" (the critics' gradient plus a BC term) or "awac"
    # (regression onto the replay's own chunks, weighted by their advantage)
    actor: str = "td3bc"
    bc_weight: float = 0.4  # td3bc: of the BC term of the actor loss (TD3+BC's 1 / 2.5)
    awac_temperature: float = 1.0  # awac: of the weights exp(A / (T * std A))
    reference: bool = False  # IBRL: the critics pick the BC actor's chunk or the RL actor's
    residual: float = 0.2  # > 0: the actor's chunk is BC's plus at most this per command
    augment_pad: int = 4  # BC's random image shift (DrQ), pixels
    seed: int = 0

    @property
    def chunk_dim(self) -> int:
        return self.horizon * self.action_dim

    def to_dict(self) -> dict:
        return asdict(self)


# the fields BC does not read and that change no tensor's shape: runs that differ only in
# them share a BC fit (refine's bc_cache)
LEARNER_ONLY = (
    "target_critics",
    "mc_bound",
    "utd",
    "batch",
    "tau",
    "warmup_updates",
    "actor",
    "bc_weight",
    "awac_temperature",
    "reference",
    "residual",
)


@dataclass(frozen=True)
class RefineConfig:
    rounds: int = 3
    rollouts_per_round: int = 8
    demos: int = 50  # successful demonstrations for BC and the offline half of every batch
    updates_per_decision: float = 1.0  # learner steps (each ``utd`` critic updates) per decision
    evaluator_epochs: int = 1  # of the refresh
    refresh_evaluator: bool = True  # False: the initial snapshot stays frozen for every round
    eval_episodes: int = 0  # deterministic evaluation rollouts after every round (0: none)
    collect_noise: float = 0.1  # std of the Gaussian noise on each collected command (native)
    image_size: int = 64  # the camera's, in the collected logs
    seed: int = 0
    # "rl": the learner of .learner on the relabelled replay; "filtered-bc": no RL, BC fitted
    # again every round on the demonstrations and every success collected so far (the bar RL
    # has to beat)
    learner: str = "rl"
    refit_steps: int = 2_000  # filtered-bc: BC steps of each round's refit
    reward: RewardConfig = RewardConfig()
    specialist: SpecialistConfig = field(default_factory=SpecialistConfig)

    def to_dict(self) -> dict:
        return asdict(self)
