"""Episode replay with Hindsight Experience Replay, n-step returns and scan histories, all vectorised.

Memory: each lidar frame is stored once per episode, as uint8 (distance / max range in 1/255 steps),
in a ring of frame slots: an episode of T steps takes T + 1 slots (the observation before every step
and the one after the last). Transitions, their `obs` and `next_obs` and every history window the
LSTM sees are index arithmetic into that ring, never copies.

Relabelling happens at sample time (as in Stable-Baselines3's HER): a sampled transition keeps its
goal-independent reward part (energy, time, switch, reversal and stall costs, and the collision flag)
and recomputes the goal-dependent part with one batched `compute_reward`. Strategies:
  none      original goals only;
  future    a uniformly drawn later position of the same episode;
  near      a position within `near_window` steps after the sampled one;
  priority  the paper's: near with probability p, else a farther position; p = 0.7 for the first
            `switch_epoch` epochs, then 0.3.
Timeouts are not terminal: a return that reaches the end of an episode without a collision or a
success bootstraps from the last observation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .config import HERConfig

RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
SuccessFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Episode:
    """One finished episode, as the trainer collected it."""

    lidar: np.ndarray  # (T + 1, rows * cols) float in [0, 1]
    state: np.ndarray  # (T + 1, S) goal-independent state features
    achieved: np.ndarray  # (T + 1, 3) achieved goals (joints)
    goal: np.ndarray  # (3,)
    action: np.ndarray  # (T, A) the stored action representation
    collision: np.ndarray  # (T,) bool
    cost: np.ndarray  # (T,) goal-independent reward part (a cost)


def quantise(lidar: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(lidar) * 255.0), 0, 255).astype(np.uint8)


def dequantise(q: np.ndarray) -> np.ndarray:
    return q.astype(np.float32) * np.float32(1.0 / 255.0)


class EpisodeReplay:
    """A ring of frame slots plus a table of the episodes that still lie whole in it."""

    def __init__(self, capacity_steps: int, n_lidar: int, state_dim: int, action_dim: int,
                 history: int, her: HERConfig, gamma: float, n_step: int,
                 reward_fn: RewardFn, success_fn: SuccessFn, seed: int = 0):
        self.cap = int(capacity_steps)
        self.history, self.her, self.gamma, self.n_step = history, her, gamma, n_step
        self.reward_fn, self.success_fn = reward_fn, success_fn
        self.lidar = np.zeros((self.cap, n_lidar), dtype=np.uint8)
        self.state = np.zeros((self.cap, state_dim), dtype=np.float32)
        self.achieved = np.zeros((self.cap, 3), dtype=np.float32)
        # Transition arrays are indexed by the slot of the observation before the step.
        self.action = np.zeros((self.cap, action_dim), dtype=np.float32)
        self.collision = np.zeros(self.cap, dtype=bool)
        self.cost = np.zeros(self.cap, dtype=np.float32)
        self.ep_start = np.zeros(0, dtype=np.int64)  # slot of frame 0
        self.ep_len = np.zeros(0, dtype=np.int64)  # T (transitions)
        self.ep_goal = np.zeros((0, 3), dtype=np.float32)
        self.head = 0  # next free slot
        self.wrapped = False
        self.rng = np.random.default_rng(seed)
        self.epoch = 0  # the priority strategy's schedule reads it

    # ------------------------------------------------------------------ storing
    @property
    def n_transitions(self) -> int:
        return int(self.ep_len.sum())

    @property
    def n_episodes(self) -> int:
        return int(self.ep_len.size)

    def bytes_per_step(self) -> float:
        """Bytes of storage per stored step (frame slot) across all arrays."""
        arrays = (self.lidar, self.state, self.achieved, self.action, self.collision, self.cost)
        return sum(a.nbytes for a in arrays) / self.cap

    def add(self, ep: Episode) -> None:
        T = int(ep.action.shape[0])
        n = T + 1
        if n > self.cap:
            raise ValueError("episode longer than the replay capacity")
        slots = (self.head + np.arange(n)) % self.cap
        self._evict(slots)
        self.lidar[slots] = quantise(ep.lidar)
        self.state[slots] = ep.state
        self.achieved[slots] = ep.achieved
        self.action[slots[:-1]] = ep.action
        self.collision[slots[:-1]] = ep.collision
        self.cost[slots[:-1]] = ep.cost
        self.ep_start = np.append(self.ep_start, self.head)
        self.ep_len = np.append(self.ep_len, T)
        self.ep_goal = np.vstack([self.ep_goal, np.asarray(ep.goal, dtype=np.float32)[None]])
        self.wrapped = self.wrapped or self.head + n >= self.cap
        self.head = int((self.head + n) % self.cap)

    def _evict(self, slots: np.ndarray) -> None:
        """Drop the episodes whose slots the new one overwrites (vectorised over episodes).

        Taken slots are counted with a prefix sum over the ring laid out twice, so an episode that
        wraps around the end is one contiguous range [start, start + T].
        """
        if self.ep_len.size == 0:
            return
        taken = np.zeros(2 * self.cap, dtype=np.int64)
        taken[slots] = 1
        taken[slots + self.cap] = 1
        prefix = np.concatenate([[0], np.cumsum(taken)])
        hits = prefix[self.ep_start + self.ep_len + 1] - prefix[self.ep_start]
        keep = hits == 0
        self.ep_start, self.ep_len, self.ep_goal = self.ep_start[keep], self.ep_len[keep], self.ep_goal[keep]

    # ------------------------------------------------------------------ sampling
    def _near_prob(self) -> float:
        h = self.her
        return h.near_prob_early if self.epoch < h.switch_epoch else h.near_prob_late

    def _relabel_offsets(self, t: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Frame index (within the episode) of the hindsight goal for each sampled step t."""
        rng, h = self.rng, self.her
        u = rng.random(t.shape)
        future = t + 1 + np.floor(u * (T - t)).astype(np.int64)  # uniform in [t+1, T]
        near_hi = np.minimum(t + h.near_window, T)
        near = t + 1 + np.floor(u * (near_hi - t)).astype(np.int64)  # uniform in [t+1, t+window]
        if h.strategy == "future":
            return future
        if h.strategy == "near":
            return near
        # priority: near with p, else farther (t+window, T] where that exists.
        far_lo = t + h.near_window + 1
        has_far = far_lo <= T
        far = far_lo + np.floor(u * np.maximum(T - far_lo + 1, 1)).astype(np.int64)
        pick_near = (rng.random(t.shape) < self._near_prob()) | ~has_far
        return np.where(pick_near, near, far)

    def sample(self, batch: int) -> dict[str, np.ndarray]:
        """A minibatch of n-step transitions with histories and (partly) relabelled goals."""
        if self.n_transitions == 0:
            raise ValueError("replay is empty")
        rng = self.rng
        cum = np.cumsum(self.ep_len)
        pick = rng.integers(0, cum[-1], size=batch)
        e = np.searchsorted(cum, pick, side="right")
        t = pick - (cum[e] - self.ep_len[e])  # step within its episode, uniform over transitions
        T, start = self.ep_len[e], self.ep_start[e]
        goal = self.ep_goal[e].copy()
        relabel = np.zeros(batch, dtype=bool)
        if self.her.strategy != "none":
            relabel = rng.random(batch) < self.her.ratio
            g_idx = self._relabel_offsets(t, T)
            goal[relabel] = self.achieved[(start + g_idx)[relabel] % self.cap]

        # n-step returns under the (possibly new) goal.
        n = self.n_step
        steps = t[:, None] + np.arange(n)[None]  # (B, n)
        valid = steps < T[:, None]
        s_now = (start[:, None] + np.minimum(steps, T[:, None] - 1)) % self.cap
        s_next = (s_now + 1) % self.cap
        gb = np.broadcast_to(goal[:, None], (batch, n, 3)).reshape(-1, 3)
        r = self.reward_fn(self.achieved[s_next].reshape(-1, 3), gb, self.achieved[s_now].reshape(-1, 3),
                           self.collision[s_now].reshape(-1), self.cost[s_now].reshape(-1)).reshape(batch, n)
        done = (self.collision[s_now] | self.success_fn(self.achieved[s_next].reshape(-1, 3), gb).reshape(batch, n))
        done &= valid
        # Steps count up to and including the first done, and never past the episode end.
        before_done = np.cumsum(done, axis=1) - done == 0
        use = valid & before_done
        disc = self.gamma ** np.arange(n)
        ret = (r * use * disc).sum(axis=1)
        m = use.sum(axis=1)  # steps summed (>= 1)
        terminal = (done & use).any(axis=1)
        discount = np.where(terminal, 0.0, self.gamma ** m)

        obs_frame = t
        next_frame = t + m
        return {
            **self._window(start, obs_frame, "obs_"),
            **self._window(start, next_frame, "next_"),
            "goal": goal,
            "action": self.action[(start + t) % self.cap],
            "reward": ret.astype(np.float32),
            "discount": discount.astype(np.float32),
            "relabelled": relabel,
        }

    def _window(self, start: np.ndarray, frame: np.ndarray, prefix: str) -> dict[str, np.ndarray]:
        """History of `history` frames ending at `frame`, padded by repeating the episode's first frame."""
        H = self.history
        idx = frame[:, None] - np.arange(H - 1, -1, -1)[None]  # oldest ... newest
        slots = (start[:, None] + np.maximum(idx, 0)) % self.cap
        return {prefix + "lidar": self.lidar[slots], prefix + "state": self.state[slots],
                prefix + "achieved": self.achieved[slots]}

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, np.ndarray]:
        """Arrays to save: the filled prefix of the ring, or all of it once it has wrapped."""
        used = self.cap if self.wrapped else max(self.head, 1)
        return {
            "lidar": self.lidar[:used], "state": self.state[:used], "achieved": self.achieved[:used],
            "action": self.action[:used], "collision": self.collision[:used], "cost": self.cost[:used],
            "ep_start": self.ep_start, "ep_len": self.ep_len, "ep_goal": self.ep_goal,
            "head": np.array(self.head), "epoch": np.array(self.epoch), "wrapped": np.array(self.wrapped),
        }

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        used = d["lidar"].shape[0]
        for k in ("lidar", "state", "achieved", "action", "collision", "cost"):
            getattr(self, k)[:used] = d[k]
        self.ep_start, self.ep_len = d["ep_start"].astype(np.int64), d["ep_len"].astype(np.int64)
        self.ep_goal = d["ep_goal"].astype(np.float32).reshape(-1, 3)
        self.head, self.epoch, self.wrapped = int(d["head"]), int(d["epoch"]), bool(d["wrapped"])
