"""Expert datasets as the `imitation` library's data types, and back.

The expert dataset (``expert.dataset.load_dataset``) stores, per trajectory
``traj_id``, the state and control at the ``K`` Hermite-Simpson nodes (81 by
default; the nodes are ``tf / (K - 1)`` apart, not the environment's ``dt``).
The optimal control problem is solved with the target at the origin, so a
node's state *is* the observation ``Quad2DTarget-v0`` returns there (the state
relative to the target); :func:`frame_to_trajectories` checks that every
trajectory ends at the origin.

* :func:`frame_to_trajectories`: one ``imitation.data.types.Trajectory`` per
  ``traj_id`` (``obs`` the ``K`` node states, ``acts`` the controls of the first
  ``K - 1`` nodes, ``infos=None``, ``terminal=True``), float32 like the
  environment's spaces;
* :func:`frame_to_transitions`: the same flattened by
  ``imitation.data.rollout.flatten_trajectories``;
* :func:`trajectories_to_frame`: the inverse (the last node's control, which a
  ``Trajectory`` cannot hold, comes back as NaN);
* :func:`subset_ids`: a seeded choice of trajectories from one split.

Every conversion validates its input and raises ``ValueError`` with the reason.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from imitation.data import rollout, types

from quad2d_env.dynamics import CONTROL_NAMES, STATE_NAMES

__all__ = [
    "OBS_DTYPE",
    "ACT_DTYPE",
    "REQUIRED_COLUMNS",
    "TARGET_TOLERANCE",
    "frame_to_trajectories",
    "frame_to_transitions",
    "trajectories_to_frame",
    "subset_ids",
]

# Quad2DTarget-v0: observation_space and action_space are float32 Boxes; SB3/imitation
# feed arrays of the spaces' dtype to the policy, so the demonstrations use it too.
OBS_DTYPE = np.float32
ACT_DTYPE = np.float32
REQUIRED_COLUMNS = ("traj_id", "node", *STATE_NAMES, *CONTROL_NAMES)
TARGET_TOLERANCE = 1e-3
"""How far (m, m/s, rad, rad/s) a trajectory's last node may lie from the origin; the
dataset's terminal constraint holds it to ~1e-9, the environment's arrival ball is 0.1."""


def _node_arrays(frame: pd.DataFrame, nodes: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (n,), states (n, K, 6) float64, controls (n, K, 2) float64), validated."""
    if not isinstance(frame, pd.DataFrame):
        raise ValueError(f"expected a pandas DataFrame from expert.dataset.load_dataset, got {type(frame).__name__}")
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(f"the expert frame is missing columns {missing} (needs {list(REQUIRED_COLUMNS)})")
    if frame.empty:
        raise ValueError("the expert frame holds no rows")
    values = frame[[*STATE_NAMES, *CONTROL_NAMES]].to_numpy(np.float64)
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        ids = frame["traj_id"].to_numpy()[bad]
        raise ValueError(
            f"the expert frame holds non-finite states or controls in {bad.sum()} rows "
            f"(trajectories {sorted(set(ids.tolist()))[:10]})"
        )
    f = frame.sort_values(["traj_id", "node"], kind="stable")
    ids, counts = np.unique(f["traj_id"].to_numpy(), return_counts=True)
    if nodes is None:  # the most common count; the odd trajectories out are then named
        values, freq = np.unique(counts, return_counts=True)
        K = int(values[freq == freq.max()].max())
    else:
        K = int(nodes)
    if K < 2:
        raise ValueError(f"a trajectory needs at least 2 nodes, got {K}")
    wrong = ids[counts != K]
    if len(wrong):
        raise ValueError(
            f"every trajectory must have {K} nodes; trajectories {wrong[:10].tolist()} have "
            f"{counts[counts != K][:10].tolist()}"
        )
    node = f["node"].to_numpy().reshape(len(ids), K)
    if not (node == np.arange(K)).all():
        bad_ids = ids[~(node == np.arange(K)).all(axis=1)]
        raise ValueError(f"nodes must be 0..{K - 1} once each; trajectories {bad_ids[:10].tolist()} are not")
    sorted_values = f[[*STATE_NAMES, *CONTROL_NAMES]].to_numpy(np.float64).reshape(len(ids), K, 8)
    states, controls = sorted_values[..., :6], sorted_values[..., 6:]
    if (controls < 0).any() or (controls > 1).any():
        raise ValueError("controls must lie in the action space [0, 1]")
    off = np.abs(states[:, -1]).max(axis=1) > TARGET_TOLERANCE
    if off.any():
        raise ValueError(
            f"trajectories must end at rest at the origin (the target); {ids[off][:10].tolist()} "
            f"end up to {np.abs(states[off, -1]).max():.3g} away"
        )
    return ids, states, controls


def frame_to_trajectories(frame: pd.DataFrame, nodes: int | None = None) -> list[types.Trajectory]:
    """One ``Trajectory`` per ``traj_id`` (ascending), obs float32 ``(K, 6)``, acts float32 ``(K - 1, 2)``.

    ``nodes`` is the expected node count ``K`` (default: the most common one; all
    trajectories must have it). Raises ``ValueError`` for missing columns, non-finite values,
    controls outside [0, 1], wrong or repeated nodes, or a trajectory that does not
    end at the origin.
    """
    _, states, controls = _node_arrays(frame, nodes)
    obs = states.astype(OBS_DTYPE)
    acts = controls[:, :-1].astype(ACT_DTYPE)  # the last node's control acts on no later state
    return [types.Trajectory(obs=o, acts=a, infos=None, terminal=True) for o, a in zip(obs, acts)]


def frame_to_transitions(frame: pd.DataFrame, nodes: int | None = None) -> types.Transitions:
    """The frame as imitation ``Transitions`` (``flatten_trajectories`` of :func:`frame_to_trajectories`)."""
    return rollout.flatten_trajectories(frame_to_trajectories(frame, nodes))


def trajectories_to_frame(
    trajectories: Sequence[types.Trajectory], traj_ids: Sequence[int] | None = None
) -> pd.DataFrame:
    """The inverse of :func:`frame_to_trajectories`: columns ``traj_id, node, x..q, u1, u2``.

    ``traj_ids`` name the trajectories (default ``0..n-1``). States are float64 copies
    of the float32 observations; the last node's ``u1, u2`` are NaN.
    """
    trajectories = list(trajectories)
    if traj_ids is None:
        traj_ids = range(len(trajectories))
    traj_ids = [int(i) for i in traj_ids]
    if len(traj_ids) != len(trajectories):
        raise ValueError(f"got {len(traj_ids)} ids for {len(trajectories)} trajectories")
    blocks = []
    for tid, traj in zip(traj_ids, trajectories):
        obs, acts = np.asarray(traj.obs, dtype=np.float64), np.asarray(traj.acts, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != len(STATE_NAMES) or acts.shape != (len(obs) - 1, len(CONTROL_NAMES)):
            raise ValueError(
                f"trajectory {tid}: expected obs (K, 6) and acts (K - 1, 2), got {obs.shape} and {acts.shape}"
            )
        K = len(obs)
        u = np.vstack([acts, np.full((1, len(CONTROL_NAMES)), np.nan)])
        block = {"traj_id": np.full(K, tid, dtype=np.int64), "node": np.arange(K, dtype=np.int32)}
        block.update({n: obs[:, i] for i, n in enumerate(STATE_NAMES)})
        block.update({n: u[:, i] for i, n in enumerate(CONTROL_NAMES)})
        blocks.append(pd.DataFrame(block))
    if not blocks:
        return pd.DataFrame(
            {
                c: pd.Series(dtype="int64" if c == "traj_id" else "int32" if c == "node" else "float64")
                for c in REQUIRED_COLUMNS
            }
        )
    return pd.concat(blocks, ignore_index=True)


def subset_ids(
    frame: pd.DataFrame, n: int | None, seed: int = 0, split: str = "train", split_seed: int = 0
) -> np.ndarray:
    """``n`` trajectory ids drawn with ``seed`` (without replacement) from one split of the frame.

    The split is the paper's 80/10/10 split by trajectory (``expert.dataset.split_ids``
    with ``split_seed``; 0 is the one ``train.bc`` uses), so a training subset never
    shares trajectories with the ``val`` or ``test`` ones, whatever ``seed``.
    ``n=None`` takes the whole split. Returned sorted.
    """
    from expert.dataset import split_ids

    ids = split_ids(frame["traj_id"].unique(), seed=split_seed)
    if split not in ids:
        raise ValueError(f"split must be one of {sorted(ids)}, got {split!r}")
    pool = ids[split]
    if n is None:
        return pool
    if n < 1 or n > len(pool):
        raise ValueError(f"asked for {n} trajectories of the {split!r} split, which holds {len(pool)}")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(3,)))
    return np.sort(rng.choice(pool, size=int(n), replace=False))
