"""The paper's baselines A-E (section 4.3) on the same AD loop: only the policy and the anomaly test differ.

Observation (rendered RGB-D -> cloud), execution (C MuJoCo, the suction of training), observed motion
(:class:`mjx_iad.evaluation._Observer`: flow + Kabsch/RANSAC, or the true motion) and the trajectory
score (:mod:`mjx_iad.scoring`) are the evaluation's own; this module adds

- policies: ``random`` (B: a random object pixel, u uniform on the sphere) and ``where2act`` (C, D, E:
  the Where2Act-style network's actionability over points x directions of the current cloud, an action
  drawn from the softmax of its logits over the ``top_k`` best);
- anomaly tests: ``classifier`` (A on S_0 only, B and C on S_0 and the frame after every action; a
  part's score is the maximum over frames of the mean anomaly probability of its points),
  ``joint`` (D: the observed motion of each action against the joint the network predicts for the
  touched segment, see :func:`joint_disagreement`) and ``prior`` (E: the motion prior's anticipated
  motion of each chosen action against the observed one, scored like ours).

Budget: ``steps_per_part`` actions per ground-truth movable part of the object (the paper's T_max = 15,
as ours and the oracle may spend), so every method gets the same number of interactions. Parts map
to ground-truth links by the cloud points' body ids (classifier) or by the body the cup welded to
(D, E), as ours maps its predicted masks.

Frames: camera frame (OpenCV) for clouds, actions and motions; metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

BASELINES = {
    "A": ("none", "classifier"),
    "B": ("random", "classifier"),
    "C": ("where2act", "classifier"),
    "D": ("where2act", "joint"),
    "E": ("where2act", "prior"),
}
# Methods of mjx_iad.evaluation that need these networks too (policy, test), outside the paper's A-E.
ABLATIONS = {"oracle-actions": ("oracle", "prior")}  # the twin's kinematic actions, the prior's anticipation
NETWORK_METHODS = {**BASELINES, **ABLATIONS}  # every method that loads Networks: (policy, test)
CHECKPOINTS = Path(__file__).resolve().parents[1] / "assets" / "checkpoints"


@dataclass(frozen=True)
class BaselineConfig:
    steps_per_part: int = 15  # the interaction budget per ground-truth movable part (paper: T_max = 15)
    candidate_points: int = 256  # points of the current cloud scored by the actionability network
    directions: int = 64  # directions per point (a Fibonacci sphere)
    top_k: int = 32  # the action is drawn among the best top_k candidates ...
    temperature: float = 1.0  # ... from softmax(logit / temperature)
    segment_radius: float = 0.25  # D: predicted-movable points within this distance of p form the segment
    segment_axis_cos: float = 0.9  # D: ... whose predicted axis is within acos(0.9) = 26 deg of p's


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit directions spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], -1)


# ---------------------------------------------------------------------------------------------
# The networks, loaded once per worker, with jitted batched calls
# ---------------------------------------------------------------------------------------------


class Networks:
    """The bundles a baseline needs (where2act, classifier, motion prior) and their jitted calls."""

    def __init__(self, method: str, checkpoints: dict[str, str | Path] | None = None):
        import jax

        from mjx_iad.model import checkpoint

        policy, test = NETWORK_METHODS[method]
        paths = {"where2act": CHECKPOINTS / "where2act", "classifier": CHECKPOINTS / "classifier"}
        paths["motion_prior"] = CHECKPOINTS / "motion_prior"
        paths.update({k: Path(v) for k, v in (checkpoints or {}).items() if v})
        need = set()
        if policy == "where2act" or test == "joint":
            need.add("where2act")
        if test == "classifier":
            need.add("classifier")
        if test == "prior":
            need.add("motion_prior")
        self.bundles = {name: checkpoint.load(paths[name], task=name) for name in sorted(need)}
        self.paths = {name: str(paths[name].resolve()) for name in self.bundles}
        if "where2act" in self.bundles:
            self._where2act = jax.jit(self._where2act_fn)
        if "classifier" in self.bundles:
            self._classify = jax.jit(self._classify_fn)
        if "motion_prior" in self.bundles:
            self._prior = jax.jit(self._prior_fn)

    def points(self, name: str) -> int:
        return self.bundles[name].engine_config.cloud.num_points

    def _where2act_fn(self, params, xyz, features, candidates, directions):
        import jax

        from mjx_iad.model.where2act import Where2Act

        model = self.bundles["where2act"].model
        f = model.apply({"params": params}, xyz[None], features[None], method=Where2Act.encode)
        picked = f[:, candidates]  # (1, C, d)
        logits = model.apply({"params": params}, picked, directions[None], method=Where2Act.actionability_map)
        joints = model.apply({"params": params}, f, method=Where2Act.joints)
        return logits[0], jax.tree_util.tree_map(lambda x: x[0], joints)  # (C, D), per point (N, ...)

    def where2act(self, cloud, candidates: np.ndarray, directions: np.ndarray):
        import jax.numpy as jnp

        b = self.bundles["where2act"]
        return self._where2act(
            b.params, jnp.asarray(cloud.xyz), jnp.asarray(cloud.features), candidates, jnp.asarray(directions)
        )

    def _classify_fn(self, params, xyz, features):
        import jax

        out = self.bundles["classifier"].model.apply({"params": params}, xyz[None], features[None])
        return jax.nn.sigmoid(out.point_logits[0]), jax.nn.sigmoid(out.frame_logit[0])

    def classify(self, cloud):
        import jax.numpy as jnp

        b = self.bundles["classifier"]
        return self._classify(b.params, jnp.asarray(cloud.xyz), jnp.asarray(cloud.features))

    def _prior_fn(self, params, xyz, features, index, position, direction):
        pred = self.bundles["motion_prior"].model.apply(
            {"params": params},
            xyz[None],
            features[None],
            index[None, None],
            position[None, None],
            direction[None, None],
        )
        return pred.transform[0, 0], pred.mask_logits[0, 0] > 0

    def anticipate(self, cloud, index: int, direction: np.ndarray):
        """(4, 4) the prior's motion for (p = cloud point ``index``, u), camera frame, and its mask (N,)."""
        import jax.numpy as jnp

        b = self.bundles["motion_prior"]
        xyz = jnp.asarray(cloud.xyz)
        return self._prior(
            b.params,
            xyz,
            jnp.asarray(cloud.features),
            jnp.int32(index),
            xyz[index],
            jnp.asarray(direction, jnp.float32),
        )

    def anticipate_at(self, scene, position: np.ndarray, direction: np.ndarray, seed: int):
        """The prior's motion (4, 4) and mask (N,) for an action at ``position`` (camera frame, metres) in
        the scene's current state: its own N-point cloud rendered now, p the cloud point nearest the
        position. Returns (transform, mask, index, cloud)."""
        cloud = scene.cloud(self.points("motion_prior"), seed)
        index = int(np.argmin(np.linalg.norm(np.asarray(cloud.xyz) - np.asarray(position), axis=1)))
        transform, mask = self.anticipate(cloud, index, direction)
        return np.asarray(transform, np.float64), np.asarray(mask), index, cloud


# ---------------------------------------------------------------------------------------------
# Anomaly tests
# ---------------------------------------------------------------------------------------------


def joint_disagreement(
    points: np.ndarray, motion: np.ndarray, hinge_probability: float, axis: np.ndarray, origin: np.ndarray
) -> float:
    """Baseline D's test: how far an observed motion is from any motion of the predicted joint (metres).

    ``points`` (P, 3) of the segment before the action, ``motion`` (4, 4) observed, camera frame. The
    predicted joint (type by ``hinge_probability`` > 0.5, unit ``axis``, ``origin`` on a hinge line)
    moves the points by the best-fitting amount of its one degree of freedom: for a slide the
    translation's component along the axis, for a hinge the rotation about the line by the observed
    rotation's angle projected on the axis. The score is the mean distance between the observed and
    the best joint-consistent positions: 0 when the part moves as its predicted joint allows; a
    tilted axis, a loose part or a detached one leave a residual. (Range anomalies show only where
    the motion leaves the joint's line; the network predicts no range.)
    """
    observed = points @ motion[:3, :3].T + motion[:3, 3]
    axis = axis / max(np.linalg.norm(axis), 1e-9)
    if hinge_probability > 0.5:
        from scipy.spatial.transform import Rotation

        rotvec = Rotation.from_matrix(motion[:3, :3]).as_rotvec()
        angle = float(rotvec @ axis)
        r = Rotation.from_rotvec(angle * axis).as_matrix()
        best = (points - origin) @ r.T + origin
    else:
        shift = float((observed - points).mean(axis=0) @ axis)
        best = points + shift * axis
    return float(np.linalg.norm(observed - best, axis=1).mean())


def classifier_part_scores(nets: Networks, scene, cloud, links: list[str]) -> dict[str, float]:
    """link -> mean anomaly probability of the cloud points it shows (links not shown are absent)."""
    point_p, _ = nets.classify(cloud)
    point_p = np.asarray(point_p)
    body = np.asarray(cloud.body)
    out = {}
    for link in links:
        try:
            b = scene.model.body(link).id
        except KeyError:
            continue
        shows = np.array(
            [0 <= x + 1 < len(scene.part_of_body) and scene.part_of_body[x + 1] == b for x in body]
        )
        if shows.any():
            out[link] = float(point_p[shows].mean())
    return out


# ---------------------------------------------------------------------------------------------
# One object
# ---------------------------------------------------------------------------------------------


def _where2act_action(nets: Networks, cloud, cfg: BaselineConfig, directions, rng: np.random.Generator):
    """(p, u, cloud index, per-point joints) drawn from the actionability of the current cloud."""
    import jax
    import jax.numpy as jnp

    n = len(cloud.xyz)
    candidates = np.sort(rng.choice(n, min(cfg.candidate_points, n), replace=False))
    logits, joints = nets.where2act(cloud, jnp.asarray(candidates), directions)
    logits = np.asarray(logits).reshape(-1)  # (C * D,)
    best = np.argsort(-logits)[: cfg.top_k]
    z = logits[best] / cfg.temperature
    prob = np.exp(z - z.max())
    pick = best[rng.choice(len(best), p=prob / prob.sum())]
    i, d = divmod(int(pick), directions.shape[0])
    index = int(candidates[i])
    return np.asarray(cloud.xyz[index], np.float64), directions[d], index, jax.device_get(joints)


def _segment_joint(cloud, joints, index: int, cfg: BaselineConfig):
    """D's predicted part at cloud point ``index``: its points (mask) and pooled joint (hinge prob, axis, origin)."""
    import jax
    import jax.numpy as jnp

    from mjx_iad.model.where2act import pool_joint

    xyz = np.asarray(cloud.xyz)
    movable = np.asarray(joints.movable_logit) > 0
    axis = np.asarray(joints.axis)
    near = np.linalg.norm(xyz - xyz[index], axis=1) < cfg.segment_radius
    agree = np.abs(axis @ axis[index]) > cfg.segment_axis_cos
    mask = movable & near & agree
    mask[index] = True
    pooled = pool_joint(
        jnp.asarray(xyz)[None],
        jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], joints),
        jnp.asarray(mask, jnp.float32)[None],
    )
    hinge = float(pooled.type_probability[0, 0])
    return mask, hinge, np.asarray(pooled.axis[0], np.float64), np.asarray(pooled.origin[0], np.float64)


def run_baseline(
    prep, cfg, nets: Networks, bcfg: BaselineConfig = BaselineConfig()
) -> tuple[list[dict], list]:
    """Run baseline ``cfg.method`` on a prepared object: (per examined part its scores, actions)."""
    from mjx_iad import evaluation

    policy, test = BASELINES[cfg.method]
    scene = prep.scene
    rng = np.random.default_rng(prep.seed)
    links = [p["link"] for p in prep.row["parts"]]
    directions = fibonacci_sphere(bcfg.directions) @ _random_rotation(prep.seed).T
    n_points = nets.points(next(iter(nets.bundles)))
    frames: list[dict[str, float]] = []  # A-C: per rendered frame (S_0 first) the score of each part it shows
    counts: dict[str, int] = {}
    tracks: dict[str, dict] = {}  # link -> points, observer, anticipated, observed (D, E)
    actions = []

    def classify(step_seed: int):
        cloud = scene.cloud(nets.points("classifier"), step_seed)
        frames.append(
            {link: float(s) for link, s in classifier_part_scores(nets, scene, cloud, links).items()}
        )

    if test == "classifier":
        classify(prep.seed)
    budget = 0 if policy == "none" else bcfg.steps_per_part * len(links)
    for t in range(budget):
        seed_t = prep.seed + 7919 * (t + 1)
        cloud = scene.cloud(n_points, seed_t) if policy == "where2act" else None
        index, joints = None, None
        if policy == "random":
            act = evaluation._random_action(scene, None, rng)
            if act is None:
                break
            p_c, u_c = act
        else:
            p_c, u_c, index, joints = _where2act_action(nets, cloud, bcfg, directions, rng)
        seg = None
        if test == "joint":
            seg = _segment_joint(cloud, joints, index, bcfg)
        elif test == "prior":
            if nets.points("motion_prior") == n_points:
                transform, mask = nets.anticipate(cloud, index, u_c)
            else:  # the prior was trained at another N: its own cloud, nearest point
                transform, mask, index, cloud = nets.anticipate_at(scene, p_c, u_c, seed_t)
            seg = (np.asarray(transform, np.float64), np.asarray(mask))
        action = scene.act(p_c, u_c)
        link = action.link
        actions.append(evaluation._action_record(action, link, "baseline"))
        if link is not None:
            counts[link] = counts.get(link, 0) + 1
        if test == "classifier":
            classify(seed_t)
        elif link is not None and link in links:
            track = tracks.get(link)
            xyz = np.asarray(cloud.xyz, np.float64)
            if test == "joint":
                mask, hinge, axis, origin = seg
                points = xyz[mask]
            else:
                transform, mask = seg
                mask = mask.copy()
                mask[index] = True
                points = xyz[mask]
            if track is None:
                pts = evaluation._subset(points, cfg.trajectory_points, prep.seed)
                track = tracks[link] = {
                    "points": pts,
                    "observer": evaluation._Observer(scene, cfg, pts),
                    "anticipated": [],
                    "observed": [],
                    "residual": [],
                }
            observed = track["observer"](action)
            actions[-1]["measured"] = action.measured  # the record was written before the observation
            track["observed"].append(observed)
            if test == "joint":
                track["residual"].append(joint_disagreement(points, observed, hinge, axis, origin))
            else:
                track["anticipated"].append(transform)
    parts = []
    max_steps = cfg.anticipation.max_steps
    if test == "classifier":
        for link in dict.fromkeys(k for frame in frames for k in frame):
            shown = [frame.get(link) for frame in frames]  # None where the frame does not show the part
            # The score after k steps per part: the maximum over S_0 and the frames after the object's
            # first k * len(links) actions, the budget that k steps per part grant.
            by_steps = [
                max((v for v in shown[: 1 + k * len(links)] if v is not None), default=0.0)
                for k in range(1, max_steps + 1)
            ]
            score = max(v for v in shown if v is not None)  # the part is shown in one frame at least
            parts.append(
                {
                    "link": link,
                    "steps": counts.get(link, 0),
                    "score": score,
                    "score_relative": score,
                    "score_by_steps": by_steps,
                    "frame_scores": shown,
                    "mask_points": 0,
                }
            )
    for link, track in tracks.items():
        rec = {"link": link, "steps": len(track["observed"]), "mask_points": len(track["points"])}
        if test == "joint":
            res = np.maximum.accumulate(np.asarray(track["residual"]))
            by_steps = np.concatenate([res, np.full(max(max_steps - len(res), 0), res[-1])])[:max_steps]
            rec.update(score=float(res[-1]), score_relative=float(res[-1]), score_by_steps=by_steps.tolist())
        else:
            rec.update(
                evaluation._score_part(
                    track["points"], np.stack(track["anticipated"]), np.stack(track["observed"]), max_steps
                )
            )
            rec["trajectory"] = evaluation._trajectory_record(
                track["points"], np.stack(track["anticipated"]), np.stack(track["observed"])
            )
        parts.append(rec)
    return parts, actions


def _random_rotation(seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix()
