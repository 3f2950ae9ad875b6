"""One pick-and-place episode: a noisy-expert training episode or a successful expert demo, with the seeds it
draws from, and the arrays of a list of episodes in the file layout (:mod:`.store`). ``docs/protocol.md``
§P7 describes the episodes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from actionbind.data.pickplace.store import ALL_FIELDS, STATE_FIELDS
from actionbind.envs.pickplace.experts import NoisyDataPolicy, PlanExpert
from actionbind.envs.pickplace.simstate import SIM_FIELDS
from actionbind.envs.pickplace.tasks import TASKS, zero_shot_goals


@dataclass
class EpisodeRecord:
    """One stored episode: T actions and T + 1 states."""

    states: dict[str, list] = field(default_factory=lambda: {k: [] for k in STATE_FIELDS})
    sim: dict[str, list] = field(default_factory=lambda: {k: [] for k in SIM_FIELDS})
    """The simulator state of every stored state (:class:`~actionbind.envs.pickplace.simstate.SimState` rows)."""
    actions: list = field(default_factory=list)
    action_type: list = field(default_factory=list)
    cube: list = field(default_factory=list)
    expert: list = field(default_factory=list)
    seed: int = 0
    spawn: np.ndarray | None = None
    yaw: np.ndarray | None = None
    attempt: int = 0
    success: bool = False
    invalid: bool = False

    def add_state(self, env, info: dict) -> None:
        obs = env.last_observation
        for k, v in (("crops", obs.crops), ("boxes", obs.boxes), ("held", obs.held),
                     ("positions", info["positions"]), ("fallback", obs.fallback)):
            self.states[k].append(v)
        for k, v in env.last_state.arrays().items():
            self.sim[k].append(v)

    def add_action(self, info: dict, from_expert: bool) -> None:
        self.actions.append(info["action"])
        self.action_type.append(int(info["action_type"] == "place"))
        self.cube.append(info["cube"])
        self.expert.append(int(from_expert))

    def drop_last(self) -> None:
        """Forget the last transition and its state (an invalid episode's final action)."""
        for k in STATE_FIELDS:
            self.states[k].pop()
        for k in SIM_FIELDS:
            self.sim[k].pop()
        for lst in (self.actions, self.action_type, self.cube, self.expert):
            lst.pop()

    @property
    def length(self) -> int:
        return len(self.actions)


def attempt_seeds(seed: int, domain: int, attempt: int) -> tuple[int, np.random.Generator]:
    """(env reset seed, policy generator) of attempt ``attempt`` (see the module docstring)."""
    reset_ss, policy_ss = np.random.SeedSequence(int(seed), spawn_key=(int(domain), int(attempt))).spawn(2)
    return int(reset_ss.generate_state(1, np.uint64)[0]), np.random.default_rng(policy_ss)


def _start(env, seed: int, attempt: int, domain: int):
    reset_seed, rng = attempt_seeds(seed, domain, attempt)
    _, info = env.reset(seed=reset_seed)
    ep = EpisodeRecord(seed=reset_seed, spawn=info["spawn"], yaw=info["yaw"], attempt=attempt)
    ep.add_state(env, info)
    return ep, info, rng


def train_episode(env, policy: NoisyDataPolicy, seed: int, attempt: int) -> EpisodeRecord | str:
    """One training episode (protocol §P7) or the reason it is dropped: "zero_shot" or "empty" (invalid at once)."""
    ep, info, rng = _start(env, seed, attempt, 0)
    while True:
        action, from_expert = policy.act(info["positions"], info["held"], rng)
        _, _, terminated, truncated, info = env.step(action)
        ep.add_action(info, from_expert)
        ep.add_state(env, info)
        if info["invalid"]:
            ep.invalid = True
            ep.drop_last()
            break
        if zero_shot_goals(info["positions"], info["held"]):
            return "zero_shot"
        if terminated or truncated:
            ep.success = bool(info["success"])
            break
    return ep if ep.length else "empty"


def demo_episode(env, task: str, seed: int, attempt: int) -> EpisodeRecord | str:
    """One noiseless expert demo of ``task`` or why it is not kept: "no_plan", "invalid", "failed"."""
    ep, info, _ = _start(env, seed, attempt, 1 + TASKS.index(task))
    expert = PlanExpert(task)
    if not expert.reset(info["positions"]):
        return "no_plan"
    while not expert.done:
        _, _, terminated, truncated, info = env.step(expert.act(info["positions"], info["held"]))
        ep.add_action(info, True)
        ep.add_state(env, info)
        if info["invalid"]:
            return "invalid"
        if terminated or truncated:
            break
    if not info["success"]:
        return "failed"
    ep.success = True
    return ep


# -- files -----------------------------------------------------------------------------------------------

def _arrays(episodes: list[EpisodeRecord], first_episode: int = 0, first_state: int = 0) -> dict[str, np.ndarray]:
    """Stack records into the file layout, indices offset by the given episode and state counts; the simulator
    states come along as ``sim_<name>`` [S, ...] (:data:`SIM_FIELDS`; the dataset writer ignores them)."""
    out: dict[str, list] = {k: [] for k in ALL_FIELDS}
    sim: dict[str, list] = {k: [] for k in SIM_FIELDS}
    s = first_state
    for i, ep in enumerate(episodes):
        for k in STATE_FIELDS:
            out[k].extend(ep.states[k])
        for k in SIM_FIELDS:
            sim[k].extend(ep.sim[k])
        T = ep.length
        out["actions"].extend(ep.actions)
        for k in ("action_type", "cube", "expert"):
            out[k].extend(getattr(ep, k))
        out["state"].extend(range(s, s + T))
        out["episode"].extend([first_episode + i] * T)
        out["step"].extend(range(T))
        for k, v in (("episode_start", s), ("episode_length", T), ("episode_seed", ep.seed), ("spawn", ep.spawn),
                     ("yaw", ep.yaw), ("attempt", ep.attempt), ("success", ep.success), ("invalid", ep.invalid),
                     ("truncated", False)):
            out[k].append(v)
        s += T + 1
    arrays = {k: np.asarray(v, dtype=ALL_FIELDS[k][1]).reshape((-1, *ALL_FIELDS[k][0])) for k, v in out.items()}
    arrays.update({f"sim_{k}": np.asarray(v, dtype=SIM_FIELDS[k][1]).reshape((-1, *SIM_FIELDS[k][0]))
                   for k, v in sim.items()})
    return arrays


