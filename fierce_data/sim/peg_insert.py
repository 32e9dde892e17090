"""MetaWorld ``peg-insert-side-v3`` rollouts recorded as ROS2 MCAP robot logs, and same-state
branches for ranking supervision.

Needs the ``[sim]`` extra (metaworld, mujoco) and an OpenGL for off-screen rendering; on a
headless machine Debian's ``libosmesa6`` with ``MUJOCO_GL=osmesa`` (set here by default).

**The policy acts in chunks.** At each replan time t (every H control steps) the chunked
scripted policy plans H commands by running MetaWorld's scripted policy forward on a snapshot
of the simulator, adds its action noise, scales the motion by the rollout's speed (drawn per
rollout: some executions are slow), with a small chance per chunk opens the gripper for the
whole chunk (a lapse: what it holds falls), publishes the whole chunk as one
``fierce_msgs/msg/ActionChunk`` stamped t (the time of the observation it was computed from),
and executes it open-loop. An episode that ends inside a chunk (success, failure, deadline, an
external stop) leaves a realized length below H in the log.

**Failures are not only deadlines.** Predefined failure terminations (:class:`FailureMonitor`:
the grasp missed or stalled, the peg dropped, pushed out of reach, the arm stuck) end an
episode as ``termination: failure`` at the moment they happen, and MetaWorld's 500-step limit
stays a ``deadline``; with the lapses, the speeds and the worn grippers, failures come early
and successes late, so the elapsed time alone does not tell them apart.

**The gripper wears** (:class:`Gripper`). Each rollout's robot has a gripper of strength s and
fade r, drawn per rollout (``CorpusSpec.grip_strength``, ``CorpusSpec.grip_fade``). The
simulator applies a closing command c as c · (s − r · h), where h is the closing effort the
gripper has spent in this episode (the sum of its closing commands: a motor that weakens as it
heats and does not cool within an episode); the log records the command as sent. MetaWorld's
fingers are position-controlled, so a weaker applied grip holds the peg with the fingers wider
apart: the measured opening creeps up while the grip fades (0.30 at full grip, 0.43 when it
reaches zero, measured in MuJoCo), then the fingers give way and the peg falls. The fade is a
modelling choice. The commands do not show it; the measured opening and the camera do, about a
second before the drop. That is what an evaluator can read at a fixed elapsed time and a clock
cannot.

**A learned policy** plans through :func:`run_rollout`'s ``planner``: at each decision it gets
what the robot logs, the latest camera frame as recorded (JPEG, decoded) and the canonical
proprio state (:func:`observation_state`), and returns H commands in MetaWorld's units
(:data:`COMMAND_SCALE` converts canonical chunks to them); its rollouts are logged like the
scripted policies'.

The parts: here the simulator and its rollouts (:class:`PegInsertSim`, :func:`run_rollout`);
:mod:`.peg_insert_log` writes a rollout as the robot's log with its outcome sidecar;
:mod:`.peg_insert_branches` runs the same-state branches; :mod:`.peg_insert_corpus` records a
whole corpus in worker processes (:func:`~.peg_insert_corpus.generate_corpus`, the
``fierce sim generate`` command line).
"""

from __future__ import annotations

import copy
import os
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ENV_NAME = "peg-insert-side-v3"
CONTROL_DT_NS = 12_500_000  # MetaWorld: frame_skip 5 x 2.5 ms
MAX_STEPS = 500  # MetaWorld's max_path_length: the task deadline T_max


@dataclass(frozen=True)
class PolicySpec:
    policy_id: str
    round: int
    noise: float  # std of the Gaussian action noise added to every planned command
    lapse: float = 0.0  # chance per chunk that it opens the gripper (drops what it holds)
    speed: tuple[float, float] = (1.0, 1.0)  # scale of the planned motion, drawn per rollout


FAILURE_MODES = ("grasp_missed", "grasp_stalled", "peg_dropped", "peg_out_of_reach", "arm_stuck")
LIFTED_M = 0.03  # the peg counts as lifted this far above its start height
LET_GO_OPENING = 0.9  # a lifted peg is let go of when the fingers open this wide
OUT_OF_REACH_M = 0.08  # an unlifted peg pushed this far from where it stood
RELEASED_M = 0.06  # the peg is not in the hand when its centre is this far from the hand
REACHED_M = 0.03  # the hand came this close to the peg (a grasp was tried) ...
MISSED_XY_M = 0.02  # ... and is over the unlifted peg ...
MISSED_RISE_M = 0.08  # ... risen this far above the peg's start: the grasp missed
STALLED_STEPS = 160  # 2 s at the peg without lifting it: the grasp stalled
STUCK_STEPS = 80  # 1 s of control steps ...
STUCK_M = 0.002  # ... in which the hand moved less than this


class FailureMonitor:
    """The corpus's predefined failure terminations, checked after every control step (the
    simulator's state, not the log): the hand risen over an unlifted peg (the grasp missed),
    the peg not lifted two seconds after the hand reached it (the grasp stalled: fingers that
    do not close), the peg lifted and then let go of (out of the hand, or the fingers wide
    open), an unlifted peg pushed out of reach, or the arm stuck (the hand still for a
    second). An episode ends at the first one, as a ``failure`` termination with d = 1;
    MetaWorld's 500-step deadline stays a ``deadline``."""

    def __init__(self, obs: np.ndarray):
        self.peg_start = obs[4:7].copy()
        self.lifted = False
        self.reached: int | None = None  # steps since the hand first reached the peg
        self.hands: deque[np.ndarray] = deque([obs[:3].copy()], maxlen=STUCK_STEPS + 1)

    def check(self, obs: np.ndarray) -> str | None:
        peg, hand = obs[4:7], obs[:3]
        rise = peg[2] - self.peg_start[2]
        self.lifted |= bool(rise >= LIFTED_M)
        self.hands.append(hand.copy())
        held = np.linalg.norm(peg - hand) < RELEASED_M
        if self.lifted and (not held or obs[3] > LET_GO_OPENING):
            return "peg_dropped"
        if self.reached is not None:
            self.reached += 1
        elif np.linalg.norm(hand - peg) < REACHED_M:
            self.reached = 0
        over = np.linalg.norm(hand[:2] - peg[:2]) < MISSED_XY_M
        risen = hand[2] - self.peg_start[2] >= MISSED_RISE_M
        if self.reached is not None and not self.lifted:
            if over and risen:
                return "grasp_missed"
            if self.reached >= STALLED_STEPS:
                return "grasp_stalled"
        pushed = np.linalg.norm(peg[:2] - self.peg_start[:2]) >= OUT_OF_REACH_M
        if not self.lifted and not held and pushed:
            return "peg_out_of_reach"
        if len(self.hands) > STUCK_STEPS:  # the last second of hand positions
            window = np.asarray(self.hands)
            if np.linalg.norm(window - window[-1], axis=1).max() < STUCK_M:
                return "arm_stuck"
        return None


@dataclass(frozen=True)
class CorpusSpec:
    """Everything that determines a corpus; the same spec gives the same bytes."""

    seed: int = 0
    rollouts: int = 30
    horizon: int = 8
    image_size: int = 128
    camera_every: int = 8  # control steps per frame: 10 Hz
    state_every: int = 2  # 40 Hz
    jpeg_quality: int = 90
    grip_strength: tuple[float, float] = (0.3, 1.0)  # s of the Gripper, drawn per rollout
    grip_fade: tuple[float, float] = (0.0, 0.006)  # r of the Gripper, drawn per rollout
    policies: tuple[PolicySpec, ...] = (  # the last round's is the reference policy
        PolicySpec("scripted-chunked-noise1.0-lapse0.02", 0, 1.0, 0.02, (0.5, 1.0)),
        PolicySpec("scripted-chunked-noise0.6-lapse0.01", 1, 0.6, 0.01, (0.5, 1.0)),
    )
    interventions: tuple[int, ...] = (5, 17)  # rollout indices stopped by an operator
    unverified: tuple[int, ...] = (8, 21)  # rollout indices whose outcome nobody checked
    branch_rollouts: tuple[int, ...] = (0, 1, 2, 3, 4, 6)  # rollouts to branch from
    branch_states: int = 2  # branch states per rollout: decisions once the peg is lifted ...
    branch_spacing: int = 48  # ... this many control steps apart
    candidates: int = 4  # candidate chunks per state, drawn from the policies in turn
    repeats: int = 8  # continuations per candidate (M)

    def to_json(self) -> dict:
        return asdict(self)


def rollout_name(index: int) -> str:
    """The log name of rollout ``index`` (its sidecar is ``<name>.outcome.yaml``)."""
    return f"rollout-{index:03d}"


def reference_policy(spec: CorpusSpec) -> PolicySpec:
    """The failure reference policy of the corpus's labels: the latest round's."""
    return max(spec.policies, key=lambda p: p.round)


def _require_simulator():
    try:
        import metaworld
        import mujoco
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
        from metaworld.policies.sawyer_peg_insertion_side_v3_policy import (
            SawyerPegInsertionSideV3Policy,
        )
    except ImportError as err:
        raise RuntimeError(
            f"the simulator corpus needs the [sim] extra (metaworld, mujoco): {err}"
        ) from None
    return metaworld, mujoco, ALL_V3_ENVIRONMENTS[ENV_NAME], SawyerPegInsertionSideV3Policy


@dataclass
class Snapshot:
    data: object
    python: dict


class Gripper:
    """The robot's gripper hardware: a closing command c is applied as c · (s − r · h), with h
    the closing effort spent so far (the sum of the closing commands since the reset; past
    h = s / r the fingers give way); opening commands are applied as sent."""

    def __init__(self, strength: float = 1.0, fade: float = 0.0):
        self.strength, self.fade = strength, fade
        self.effort = 0.0  # h

    def apply(self, action: np.ndarray) -> np.ndarray:
        applied = np.array(action, dtype=np.float32)
        if applied[3] > 0:
            grip = self.strength - self.fade * self.effort
            self.effort += float(applied[3])
            applied[3] *= np.float32(grip)
        return applied


def rollout_gripper(spec: CorpusSpec, index: int) -> Gripper:
    """Rollout ``index``'s gripper, strength and fade drawn from the spec's ranges by its own
    generator: hidden from the log (an oracle that knows it reads what no evaluator can)."""
    draws = np.random.default_rng([spec.seed, index, 5])
    strength = float(draws.uniform(*spec.grip_strength))
    return Gripper(strength, float(draws.uniform(*spec.grip_fade)))


class PegInsertSim:
    """One MetaWorld environment with snapshot / restore and a CPU renderer."""

    _PYTHON_STATE = ("curr_path_length", "_prev_obs", "_last_stable_obs", "_did_see_sim_exception")

    def __init__(self, image_size: int, benchmark_seed: int):
        metaworld, mujoco, env_class, policy_class = _require_simulator()
        # MetaWorld's scripted policies warn about their own gains on every move; noise only
        warnings.filterwarnings("ignore", message="Constant", category=UserWarning)
        self.mujoco = mujoco
        self.benchmark = metaworld.MT1(ENV_NAME, seed=benchmark_seed)
        self.env = env_class()
        self.scripted = policy_class()
        self.image_size = image_size
        self._renderer = None
        self.obs: np.ndarray | None = None
        self.reward = 0.0  # MetaWorld's shaped reward of the last step (a diagnostic)
        self.gripper = Gripper()  # the robot's hardware, set per rollout

    def reset(self, task_index: int) -> np.ndarray:
        tasks = self.benchmark.train_tasks
        self.env.set_task(tasks[task_index % len(tasks)])
        self.obs, _ = self.env.reset()
        return self.obs

    def step(self, action: np.ndarray, nominal: bool = False) -> bool:
        """Apply one command through the gripper hardware (``nominal``: as MetaWorld's, for
        the planner's look-ahead); return whether the task is solved. MetaWorld's shaped
        reward for the step (of the command as applied) is kept in :attr:`reward`."""
        applied = np.asarray(action, dtype=np.float32) if nominal else self.gripper.apply(action)
        self.obs, reward, _, _, info = self.env.step(applied)
        self.reward = float(reward)
        return bool(info["success"])

    @property
    def steps(self) -> int:
        return int(self.env.curr_path_length)

    def snapshot(self) -> Snapshot:
        python = {k: copy.deepcopy(getattr(self.env, k)) for k in self._PYTHON_STATE}
        extra = {"obs": self.obs.copy(), "effort": self.gripper.effort}
        return Snapshot(copy.copy(self.env.data), {**python, **extra})

    def restore(self, snap: Snapshot) -> None:
        self.env.data = copy.copy(snap.data)
        for key in self._PYTHON_STATE:
            setattr(self.env, key, copy.deepcopy(snap.python[key]))
        self.obs = snap.python["obs"].copy()
        self.gripper.effort = snap.python["effort"]

    def render(self) -> np.ndarray:
        mujoco = self.mujoco
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.env.model, self.image_size, self.image_size)
        self._renderer.update_scene(self.env.data, camera="corner")
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # 5x faster on OSMesa, same geometry
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return np.flipud(self._renderer.render())  # OpenGL rows run bottom-up

    def plan(self, horizon: int, noise: float, rng: np.random.Generator) -> np.ndarray:
        """H commands: the scripted policy run forward on a snapshot, plus action noise."""
        snap = self.snapshot()
        nominal = []
        for _ in range(horizon):
            action = self.scripted.get_action(self.obs)
            nominal.append(action)
            if self.steps + 1 >= MAX_STEPS or self.step(action, nominal=True):
                break
        self.restore(snap)
        while len(nominal) < horizon:  # the plan reached the goal early: hold the last command
            nominal.append(nominal[-1])
        chunk = np.asarray(nominal, dtype=np.float64) + rng.normal(0, noise, (horizon, 4))
        return np.clip(chunk, -1.0, 1.0).astype(np.float32)


@dataclass
class Rollout:
    """What was sent and observed; written to a log by :func:`~.peg_insert_log.write_rollout`."""

    name: str
    task_index: int
    policy: PolicySpec
    frames: list[tuple[int, bytes]] = field(default_factory=list)  # (step, jpeg)
    states: list[tuple[int, np.ndarray, float]] = field(default_factory=list)
    chunks: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (step, H x 4)
    commands: list[tuple[int, np.ndarray]] = field(default_factory=list)  # as sent, per step
    # MetaWorld's shaped reward after the command of control step i (the look-ahead of the
    # planner not included): a simulator diagnostic for benchmark conditions whose answer is
    # known (the oracle dense reward), never part of what the robot logs
    rewards: list[float] = field(default_factory=list)
    end_step: int = 0
    success: bool = False
    stopped_at: int | None = None  # control step of an external stop
    failure: str | None = None  # the predefined failure that ended it (FAILURE_MODES)
    speed: float = 1.0
    gripper: Gripper = field(default_factory=Gripper)
    branch_points: list[tuple[int, Snapshot, FailureMonitor]] = field(default_factory=list)

    @property
    def termination(self) -> str:
        if self.stopped_at is not None:
            return "intervention"
        if self.success:
            return "success"
        return "failure" if self.failure else "deadline"


def _encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    ok, buffer = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    assert ok
    return buffer.tobytes()


def _observe(
    sim: PegInsertSim, rollout: Rollout, spec: CorpusSpec, step: int, final: bool = False
) -> None:
    if step % spec.camera_every == 0 or final:
        rollout.frames.append((step, _encode_jpeg(sim.render(), spec.jpeg_quality)))
    if step % spec.state_every == 0 or final:
        rollout.states.append((step, sim.obs[:3].copy(), float(sim.obs[3])))


def policy_chunk(
    sim: PegInsertSim, policy: PolicySpec, speed: float, horizon: int, rng: np.random.Generator
) -> np.ndarray:
    """The policy's next chunk: the scripted plan with its noise, the motion scaled by the
    rollout's speed, and with probability ``lapse`` the gripper opened for the whole chunk."""
    chunk = sim.plan(horizon, policy.noise, rng)
    chunk[:, :3] *= np.float32(speed)
    if policy.lapse > 0 and rng.random() < policy.lapse:
        chunk[:, 3] = -1.0
    return chunk


# canonical command = scale * native + offset (the source manifest's declarations: one action
# unit is 1 cm; grip -1 opens, +1 closes, closedness 0 open, 1 closed)
COMMAND_SCALE = ((0.01, 0.01, 0.01, 0.5), (0.0, 0.0, 0.0, 0.5))

# a learned policy's chunk at a decision: (the latest camera frame as logged, decoded to RGB,
# the canonical proprio state) -> H native commands
Planner = Callable[[np.ndarray, np.ndarray], np.ndarray]


def observation_state(obs: np.ndarray) -> np.ndarray:
    """The canonical proprio state restore writes for a step: the end-effector position (m)
    and the gripper's closedness (1 - the fingers' opening)."""
    return np.array([obs[0], obs[1], obs[2], 1.0 - obs[3]], np.float32)


def _planned(planner: Planner, rollout: Rollout, sim: PegInsertSim, horizon: int) -> np.ndarray:
    frame = cv2.imdecode(np.frombuffer(rollout.frames[-1][1], np.uint8), cv2.IMREAD_COLOR)
    chunk = planner(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), observation_state(sim.obs))
    return np.clip(np.asarray(chunk, np.float32).reshape(horizon, 4), -1.0, 1.0)


def run_rollout(
    sim: PegInsertSim,
    spec: CorpusSpec,
    index: int,
    stop_at: int | None = None,
    branch_states: int = 0,
    planner: tuple[PolicySpec, Planner] | None = None,
) -> Rollout:
    """One rollout of the policy of ``index``'s round; it ends at success, a predefined
    failure (:class:`FailureMonitor`), the deadline or ``stop_at``. With ``branch_states``,
    the simulator is saved at that many decisions once the peg is lifted
    (``branch_spacing`` apart, at least H steps before the deadline) for
    :func:`~.peg_insert_branches.run_branches`. ``planner`` (a learned policy's spec and
    :data:`Planner`) plans the chunks instead, from what the robot logs: the latest frame and
    the proprio state."""
    policy = planner[0] if planner else spec.policies[index % len(spec.policies)]
    rng = np.random.default_rng([spec.seed, index])
    rollout = Rollout(rollout_name(index), index, policy)
    monitor = FailureMonitor(sim.reset(index))
    rollout.speed = float(rng.uniform(*policy.speed))
    sim.gripper = rollout.gripper = rollout_gripper(spec, index)
    step, solved, failure = 0, False, None
    while True:
        _observe(sim, rollout, spec, step)
        if step % spec.horizon == 0:
            due = not rollout.branch_points or step - rollout.branch_points[-1][0] >= (
                spec.branch_spacing
            )
            room = step + spec.horizon < MAX_STEPS
            if len(rollout.branch_points) < branch_states and monitor.lifted and due and room:
                rollout.branch_points.append((step, sim.snapshot(), copy.deepcopy(monitor)))
            if planner:
                chunk = _planned(planner[1], rollout, sim, spec.horizon)
            else:
                chunk = policy_chunk(sim, policy, rollout.speed, spec.horizon, rng)
            rollout.chunks.append((step, chunk))
        action = rollout.chunks[-1][1][step % spec.horizon]
        rollout.commands.append((step, action))
        solved = sim.step(action)
        rollout.rewards.append(sim.reward)
        failure = None if solved else monitor.check(sim.obs)
        step += 1
        if solved or failure or step >= MAX_STEPS or (stop_at is not None and step >= stop_at):
            break
    rollout.end_step, rollout.success, rollout.failure = step, solved, failure
    if stop_at is not None and not solved and not failure and step < MAX_STEPS:
        rollout.stopped_at = step
    _observe(sim, rollout, spec, step, final=True)
    return rollout
