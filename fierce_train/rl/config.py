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

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SpecialistConfig:
    horizon: int = 8
    action_dim: int = 4
    state_dim: int = 4
    image_size: int = 48  # the encoder's input (48 px: a third of 64 px's learner step on a CPU)
    hidden: tuple[int, ...] = (256, 256)
    critics: int = 10
    target_critics: int = 2  # the random subset of the target (RLPD)
    utd: int = 2  # critic updates per actor update
    batch: int = 64
    learning_rate: float = 3e-4
    temperature_init: float = 0.1
    bc_steps: int = 10_000  # 2 000 imitate far worse (benchmarks/bc_probe.py)
    bc_batch: int = 64
    bc_weight: float = 10.0  # bc_loss on the demonstrations' rows, added to the actor loss in RL
    augment_pad: int = 4
    shared_encoder: bool = False  # True: the critic trains the encoder the actor reads
    seed: int = 0

    @property
    def chunk_dim(self) -> int:
        return self.horizon * self.action_dim

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RefineConfig:
    rounds: int = 3
    rollouts_per_round: int = 8
    demos: int = 50  # successful demonstrations for BC and the offline half of every batch
    updates_per_decision: float = 1.0  # learner steps (each ``utd`` critic updates) per decision
    evaluator_epochs: int = 1  # of the refresh
    refresh_evaluator: bool = True  # False: the initial snapshot stays frozen for every round
    eval_episodes: int = 0  # deterministic evaluation rollouts after every round (0: none)
    collect_noise: float = 1.0  # the std scale of collected chunks (1: the fitted spread)
    image_size: int = 64  # the camera's, in the collected logs
    seed: int = 0
    # "sac": RL on the relabelled replay; "filtered-bc": no RL, BC fitted again every round on
    # the demonstrations and every success collected so far (the bar RL has to beat)
    learner: str = "sac"
    reward: RewardConfig = RewardConfig()
    specialist: SpecialistConfig = field(default_factory=SpecialistConfig)

    def to_dict(self) -> dict:
        return asdict(self)
