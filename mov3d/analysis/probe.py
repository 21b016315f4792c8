"""``mov3d probe``: a linear probe of what a frozen encoder learned, for a robot policy.

MAE's linear probe asks whether ImageNet classes are linearly readable from frozen features; a policy needs
*where things are*. So, per encoder (random init, MAE*, GeoLink, the encoder inside a finetuned policy, or a
pretraining snapshot), the method's steps, in order:

1. ``collect_scenes``: Meta-World episodes with their own seeded layouts (``reset(PROBE_SEEDS[0] + e)``, a seed
   range disjoint from demonstrations, evaluation and pretraining scenes); the scripted expert acts and
   ``frames_per_episode`` states evenly spaced along its trajectory (``frame_steps``) are rendered *as the policy
   sees them* (``policy_views``: cameras -> merged cloud cropped to ``policy.bounds`` -> the policy's five
   orthographic views, the sequence of ``mov3d.sim.policies.cloud_decision``). Targets per frame, in metres:
   ``object`` (the first object's position), ``goal`` (the goal site) and ``gripper`` (the end effector).
2. ``encoder_features``: the frozen encoder on those views (as ``MultiviewPolicy.encoder_features`` feeds it:
   normalised RGB, resized to the encoder's size if needed); per view the patch tokens mean-pooled and the CLS
   token, concatenated over the views: one vector of V * 2 * D numbers per frame. A hyperbolic (GeoLink)
   encoder is probed in the tangent space at the origin (``encode``'s ``cls``/``patches``, the log map of its
   hyperboloid points): the Euclidean features the policy fuses, not the hyperboloid coordinates.
3. ``split_episodes``: by episode, per task: ``test_episodes`` of each task's episodes are held out (every
   frame of an episode on one side).
4. ``select_lambda``: one ridge penalty per encoder and quantity, chosen from a log-spaced grid by group
   k-fold cross-validation over the *training* episodes (``group_folds``).
5. ``fit_ridge`` on all training frames (features standardised with the training mean and scale), then
   ``r2_score`` on the held-out episodes, per coordinate, averaged over a quantity's three coordinates.

The math (X: n x d features, Y: n x T targets, standardised X_s = (X - mu) / sigma, centred Y_c = Y - mean(Y)):

    w(lam) = argmin_w ||Y_c - X_s w||^2 + lam ||w||^2 = (X_s^T X_s + lam I)^-1 X_s^T Y_c
           = V diag(s / (s^2 + lam)) U^T Y_c             with X_s = U diag(s) V^T (thin SVD, float64)
    y_hat(x) = mean(Y) + ((x - mu) / sigma) w

The SVD form is the normal equations' solution without forming X^T X (stable for d > n and tiny lam), and one
SVD serves every lam of the grid.

    R^2 = 1 - SS_res / SS_tot,  SS_res = sum_i (y_i - y_hat_i)^2,  SS_tot = sum_i (y_i - mean_test(y))^2

over the held-out frames (SS_tot around the held-out mean: predicting the test mean scores 0). Tasks are
pooled, so R^2 also credits telling the tasks apart; ``r2_within_task`` takes SS_tot around each task's own
held-out mean instead (how much of the layout variation *within* a task is read). A coordinate that does not
vary among the held-out frames (standard deviation below ``MIN_STD_M``, 1 mm: e.g. a button's height, or any
coordinate within one task that fixes it) has no R^2 (NaN; left out of the quantity's mean).

Cross-validation (step 4): the training episodes are dealt into k folds (a seeded permutation); for each lam,
every fold is predicted by a ridge fitted on the others (standardisation refitted there too), and the score
is the pooled out-of-fold R^2, 1 - sum_folds SS_res / SS_tot(training frames), averaged over coordinates; the
best score wins, ties to the larger lam.

Everything is seeded and float64 after the encoder: the same inputs give the same table bytes.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

log = logging.getLogger(__name__)

QUANTITIES = ("object", "goal", "gripper")  # each a 3-D position in metres (Meta-World's world frame)
COORDS = ("x", "y", "z")
#: A coordinate whose spread among the scored frames is below this (metres, standard deviation around the mean
#: R^2 uses) is not scored: its R^2 would divide by rounding noise (a button's height, fixed by the task).
MIN_STD_M = 1e-3


# ---------------------------------------------------------------------------------------------- encoders


def parse_encoder_specs(items: list[str]) -> dict[str, str]:
    """``["NAME=SPEC", ...]`` -> ``{NAME: SPEC}`` in the given order (a bare SPEC is named after its folder; the
    specs parsed once, ``mov3d.policy.encoder_spec``)."""
    from mov3d.policy.encoder_spec import parse_encoder_args

    return {a.name: a.spec.text for a in parse_encoder_args(items)}


def load_probe_encoder(spec: str):
    """A frozen encoder (eval mode) from ``spec`` (``EncoderSpec``, a policy run folder accepted: the encoder inside
    it; a scratch spec: drawn as ``mov3d train finetune`` draws it, torch seed
    ``finetune.seed + 17`` of base.toml: the scratch policy's encoder before training, training seed 0)."""
    from mov3d.policy.encoder_spec import EncoderSpec

    return EncoderSpec.parse(spec, policies=True).load_frozen()


def encoder_features(encoder, views_u8: np.ndarray, views) -> np.ndarray:
    """Frozen features of policy views: uint8 [B, V, S, S, 3] -> float64 [B, V * 2 * D].

    The encoder sees what the policy's encoder branch sees (``MultiviewPolicy.encoder_features``): ImageNet-
    normalised RGB, bilinearly resized to the encoder's image size if it differs. Per view: mean over the patch
    tokens (D), then the CLS token (D); views in the given order. Tangent-space features for GeoLink."""
    import torch

    x = torch.from_numpy(np.ascontiguousarray(views_u8.transpose(0, 1, 4, 2, 3)))  # [B, V, 3, S, S] uint8
    b = x.shape[0]
    with torch.no_grad():
        out = encoder.encode_images(x, list(views))  # the encoder's own preprocessing (encoder.json)
    pooled = out["patches"].mean(dim=2)  # [B, V, D]
    f = torch.cat([pooled, out["cls"]], dim=-1)  # [B, V, 2D]
    return f.reshape(b, -1).double().numpy()


# ---------------------------------------------------------------------------------------------- scenes


def frame_steps(n_steps: int, k: int) -> list[int]:
    """``k`` step indices evenly spaced over a trajectory of ``n_steps`` actions, 0 (the reset) and
    ``n_steps`` (after the last action) included; fewer when the trajectory is shorter than ``k``."""
    if k <= 1:
        return [0]
    return sorted({int(round(t)) for t in np.linspace(0, n_steps, k)})


def policy_views(sim, bounds, views, size: int) -> np.ndarray:
    """The policy's input images of the current state: uint8 [V, S, S, 3] (as an evaluated policy's
    ``act_on_cloud`` renders them from ``sim.base.policy_cloud``: ``mov3d.policy.inputs.cloud_views``)."""
    from mov3d.policy.inputs import ViewSettings, cloud_views
    from mov3d.sim.base import policy_cloud

    xyz, rgb = policy_cloud(sim, bounds)
    views_rgb, _, _ = cloud_views(xyz, rgb, ViewSettings(tuple(float(v) for v in bounds), tuple(views), int(size)))
    return views_rgb


def scene_targets(sim) -> dict[str, np.ndarray]:
    """The quantities a policy needs, at the current state (metres): the simulator's ``obj_pos`` and ``goal_pos``
    (its first object and its goal) and the end effector."""
    return {"object": sim.obj_pos, "goal": sim.goal_pos, "gripper": sim.ee_pos}


@dataclass
class ProbeData:
    """Frames of all tasks and episodes: features per encoder, targets per quantity, and whose frame it is."""

    features: dict[str, np.ndarray]  # encoder -> [N, F] float64
    targets: dict[str, np.ndarray]  # quantity -> [N, 3] float64
    episode: np.ndarray  # [N] int: a unique id per (task, episode)
    task: np.ndarray  # [N] int: index into ``tasks``
    tasks: list[str]
    seconds_render: float = 0.0  # scene stepping and rendering, all frames
    seconds_encode: dict = field(default_factory=dict)  # encoder -> seconds, all frames


def collect_scenes(tasks: list[str], episodes: int, frames_per_episode: int, seed: int, encoders: dict,
                   bounds, views, size: int, progress=None, sim_name: str = "metaworld") -> ProbeData:
    """Step 1 + 2: every task's ``episodes`` seeded episodes (reset seed ``PROBE_SEEDS[0] + e``, layout seed
    ``seed``) of simulator ``sim_name``, ``frames_per_episode`` expert states each, rendered once and encoded by
    every encoder."""
    from mov3d.sim import make_task
    from mov3d.sim.base import PROBE_SEEDS
    from mov3d.sim.episodes import rollout_expert

    if episodes > PROBE_SEEDS[1] - PROBE_SEEDS[0]:
        raise Mov3dError(f"at most {PROBE_SEEDS[1] - PROBE_SEEDS[0]:,} probe episodes per task")
    feats: dict[str, list] = {n: [] for n in encoders}
    targets: dict[str, list] = {q: [] for q in QUANTITIES}
    ep_ids, task_ids = [], []
    t_render, t_enc = 0.0, {n: 0.0 for n in encoders}
    for ti, task in enumerate(tasks):
        sim = make_task(sim_name, task, seed)  # Mov3dError for an unknown task
        try:
            for e in range(episodes):
                t0 = time.perf_counter()
                reset_seed = PROBE_SEEDS[0] + e
                roll = rollout_expert(sim, reset_seed)
                actions, success = roll.actions, roll.success
                keep = set(frame_steps(len(actions), frames_per_episode))
                sim.reset(reset_seed)  # replay the same actions from the same reset, observing at the kept steps
                imgs = []
                for t in range(len(actions) + 1):
                    if t in keep:
                        imgs.append(policy_views(sim, sim.default_bounds() if bounds is None else bounds, views, size))
                        for q, v in scene_targets(sim).items():
                            targets[q].append(v)
                        ep_ids.append(ti * episodes + e)
                        task_ids.append(ti)
                        if progress is not None:
                            progress.update(1)
                    if t < len(actions):
                        sim.step(actions[t])
                t_render += time.perf_counter() - t0
                batch = np.stack(imgs)  # [K, V, S, S, 3]
                for name, enc in encoders.items():
                    t0 = time.perf_counter()
                    feats[name].append(encoder_features(enc, batch, views))
                    t_enc[name] += time.perf_counter() - t0
                log.debug("probe: %s episode %d: %d frames (expert %s)", task, e, len(imgs),
                          "succeeded" if success is not None else "failed")
        finally:
            sim.close()
        log.info("probe: %s: %d episodes rendered and encoded", task, episodes)
    return ProbeData({n: np.concatenate(f) for n, f in feats.items()},
                     {q: np.asarray(v, np.float64) for q, v in targets.items()},
                     np.asarray(ep_ids), np.asarray(task_ids), list(tasks), t_render, t_enc)


# ---------------------------------------------------------------------------------------------- splits


def split_episodes(episode: np.ndarray, strata: np.ndarray, n_test: int, seed: int) -> np.ndarray:
    """Step 3: a boolean test mask [N]: in every stratum (task), ``n_test`` of its episodes, drawn by a seeded
    permutation, are held out with all their frames; the rest train. No episode is on both sides."""
    rng = np.random.default_rng([int(seed), 23])
    test_eps = []
    for s in np.unique(strata):
        eps = np.unique(episode[strata == s])
        if n_test >= len(eps):
            raise Mov3dError(f"--test-episodes {n_test}: a task has only {len(eps)} episodes; keep at least one "
                             f"(better several) for training")
        test_eps.extend(eps[rng.permutation(len(eps))[:n_test]].tolist())
    return np.isin(episode, test_eps)


def group_folds(groups: np.ndarray, k: int, seed: int) -> np.ndarray:
    """Fold index [N] in 0..k-1 per sample: the groups (episodes) dealt round-robin in a seeded order, so every
    group lies in one fold; ``k`` is capped at the number of groups."""
    uniq = np.unique(groups)
    k = min(int(k), len(uniq))
    if k < 2:
        raise Mov3dError(f"cross-validation needs at least 2 training episodes, got {len(uniq)}")
    order = uniq[np.random.default_rng([int(seed), 29]).permutation(len(uniq))]
    fold_of = {g: i % k for i, g in enumerate(order.tolist())}
    return np.array([fold_of[g] for g in groups.tolist()])


# ---------------------------------------------------------------------------------------------- ridge


def standardise(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean [d], scale [d]) of the training features; a constant feature gets scale 1 (it becomes 0)."""
    mu = X.mean(axis=0)
    sd = X.std(axis=0)
    return mu, np.where(sd > 1e-12 * max(1.0, float(np.abs(mu).max(initial=0.0))), sd, 1.0)


def ridge_path(X: np.ndarray, Y: np.ndarray, X_eval: np.ndarray, lambdas) -> np.ndarray:
    """Predictions of ridge fits for every lam: X [n, d], Y [n, T] (train), X_eval [m, d] -> [L, m, T].

    Standardisation and centring are fitted on (X, Y); one thin SVD X_s = U diag(s) V^T, then
    y_hat(lam) = mean(Y) + X_eval,s V diag(s / (s^2 + lam)) U^T Y_c."""
    X, Y, X_eval = (np.asarray(a, np.float64) for a in (X, Y, X_eval))
    mu, sd = standardise(X)
    y_mean = Y.mean(axis=0)
    U, s, Vt = np.linalg.svd((X - mu) / sd, full_matrices=False)  # [n, r], [r], [r, d]
    UtY = U.T @ (Y - y_mean)  # [r, T]
    XeV = ((X_eval - mu) / sd) @ Vt.T  # [m, r]
    return np.stack([y_mean + XeV @ ((s / (s * s + lam))[:, None] * UtY) for lam in lambdas])


@dataclass
class Ridge:
    """A fitted ridge probe: y_hat = intercept + ((x - mean) / scale) @ coef."""

    mean: np.ndarray  # [d]
    scale: np.ndarray  # [d]
    coef: np.ndarray  # [d, T]
    intercept: np.ndarray  # [T]
    lam: float

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.intercept + ((np.asarray(X, np.float64) - self.mean) / self.scale) @ self.coef


def fit_ridge(X: np.ndarray, Y: np.ndarray, lam: float) -> Ridge:
    """Step 5: w = V diag(s / (s^2 + lam)) U^T Y_c on standardised X (see the module docstring)."""
    X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
    Y2 = Y.reshape(len(Y), -1)
    mu, sd = standardise(X)
    y_mean = Y2.mean(axis=0)
    U, s, Vt = np.linalg.svd((X - mu) / sd, full_matrices=False)
    coef = Vt.T @ ((s / (s * s + lam))[:, None] * (U.T @ (Y2 - y_mean)))  # [d, T]
    return Ridge(mu, sd, coef, y_mean, float(lam))


def r2_score(Y: np.ndarray, Y_hat: np.ndarray, strata: np.ndarray | None = None, min_std: float = 0.0) -> np.ndarray:
    """Per column: 1 - SS_res / SS_tot, SS_tot around the column's mean (or, with ``strata``, around each
    stratum's own mean, summed). NaN where the column does not vary: SS_tot / n <= ``min_std``^2 (or, with
    ``min_std`` 0, SS_tot is 0 up to rounding)."""
    Y = np.asarray(Y, np.float64).reshape(len(Y), -1)
    Y_hat = np.asarray(Y_hat, np.float64).reshape(len(Y), -1)
    ss_res = ((Y - Y_hat) ** 2).sum(axis=0)
    if strata is None:
        ss_tot = ((Y - Y.mean(axis=0)) ** 2).sum(axis=0)
    else:
        ss_tot = sum(((Y[strata == s] - Y[strata == s].mean(axis=0)) ** 2).sum(axis=0) for s in np.unique(strata))
    ok = _varies(ss_tot, Y, min_std)
    return np.where(ok, 1.0 - ss_res / np.where(ok, ss_tot, 1.0), np.nan)


def _varies(ss_tot: np.ndarray, Y: np.ndarray, min_std: float) -> np.ndarray:
    """Columns whose spread is real: SS_tot / n > min_std^2, and above rounding noise of Y's magnitude."""
    return (ss_tot > 1e-20 * np.maximum(1.0, (Y**2).sum(axis=0))) & (ss_tot > len(Y) * min_std**2)


def nanmean(a) -> float:
    a = np.asarray(a, np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if len(a) else float("nan")


def select_lambda(X: np.ndarray, Y: np.ndarray, groups: np.ndarray, lambdas, k: int, seed: int,
                  min_std: float = 0.0) -> tuple[float, float, np.ndarray]:
    """Step 4: (the chosen lam, its pooled out-of-fold R^2, that R^2 for every lam of the sorted grid [L]) by
    group k-fold CV on (X, Y);
    columns that do not vary (``r2_score``'s ``min_std``) are left out of the score."""
    Y = np.asarray(Y, np.float64).reshape(len(Y), -1)
    lambdas = np.asarray(sorted(float(v) for v in lambdas))
    folds = group_folds(groups, k, seed)
    ss_res = np.zeros((len(lambdas), Y.shape[1]))
    for f in range(folds.max() + 1):
        tr, va = folds != f, folds == f
        pred = ridge_path(X[tr], Y[tr], X[va], lambdas)  # [L, m, T]
        ss_res += ((pred - Y[va][None]) ** 2).sum(axis=1)
    ss_tot = ((Y - Y.mean(axis=0)) ** 2).sum(axis=0)
    ok = _varies(ss_tot, Y, min_std)
    if not ok.any():
        return float(lambdas[-1]), float("nan"), np.full(len(lambdas), np.nan)
    score = (1.0 - ss_res[:, ok] / ss_tot[ok]).mean(axis=1)  # [L]
    best = int(np.flatnonzero(score >= score.max() - 1e-12)[-1])  # ties: the larger lam
    return float(lambdas[best]), float(score[best]), score


# ---------------------------------------------------------------------------------------------- the probe


@dataclass
class ProbeRow:
    encoder: str
    quantity: str
    coord: str  # mean | x | y | z
    r2: float
    r2_within_task: float
    lam: float
    cv_r2: float
    n_train: int  # frames
    n_test: int
    train_episodes: int
    test_episodes: int
    features: int


def probe_features(name: str, X: np.ndarray, targets: dict[str, np.ndarray], episode: np.ndarray,
                   task: np.ndarray, test: np.ndarray, lambdas, cv_folds: int, seed: int,
                   min_std: float = MIN_STD_M, predictions: dict | None = None) -> list[ProbeRow]:
    """Steps 4-5 for one encoder's features X [N, F]: per quantity, lam by CV on the training episodes, the
    ridge fitted on all of them, R^2 on the held-out episodes (per coordinate and their mean; coordinates with
    a spread below ``min_std`` metres are not scored). ``predictions``, when given, receives each quantity's
    held-out predictions [n_test, 3] (for ``bootstrap_within_task``)."""
    tr = ~test
    n_tr_eps, n_te_eps = len(np.unique(episode[tr])), len(np.unique(episode[test]))
    rows = []
    for q in QUANTITIES:
        Y = targets[q]
        lam, cv_best, _ = select_lambda(X[tr], Y[tr], episode[tr], lambdas, cv_folds, seed, min_std)
        pred = fit_ridge(X[tr], Y[tr], lam).predict(X[test])
        if predictions is not None:
            predictions[q] = pred
        r2 = r2_score(Y[test], pred, min_std=min_std)
        r2w = r2_score(Y[test], pred, task[test], min_std=min_std)
        common = dict(lam=lam, cv_r2=cv_best, n_train=int(tr.sum()), n_test=int(test.sum()),
                      train_episodes=n_tr_eps, test_episodes=n_te_eps, features=int(X.shape[1]))
        rows.append(ProbeRow(name, q, "mean", nanmean(r2), nanmean(r2w), **common))
        for c, a, b in zip(COORDS, r2, r2w):
            rows.append(ProbeRow(name, q, c, float(a), float(b), **common))
    return rows


def within_task_mean_r2(targets: dict[str, np.ndarray], preds: dict[str, np.ndarray], task: np.ndarray,
                        min_std: float = MIN_STD_M) -> float:
    """The tables' "mean" column, within task: the mean over quantities of the mean over scored coordinates."""
    return nanmean([nanmean(r2_score(targets[q], preds[q], task, min_std=min_std)) for q in QUANTITIES])


def bootstrap_within_task(targets: dict[str, np.ndarray], preds: dict[str, dict[str, np.ndarray]], task: np.ndarray,
                          episode: np.ndarray, reference: str, n_boot: int = 1000, seed: int = 0,
                          min_std: float = MIN_STD_M) -> dict[str, dict[str, tuple[float, float]]]:
    """95 % percentile intervals of each encoder's within-task mean R^2, and of its difference from
    ``reference``'s, over ``n_boot`` resamples of the held-out episodes (with replacement, within each task, all
    of an episode's frames together). Every encoder is scored on the same resamples, so a difference's interval
    is paired: it carries the episodes' sampling noise once, not twice.

    targets[q] [n, 3] and preds[encoder][q] [n, 3] are the held-out frames; task, episode [n]. Returns
    {encoder: {"r2": (lo, hi), "diff": (lo, hi)}}."""
    rng = np.random.default_rng([int(seed), 0x7072])  # "pr": its own stream, apart from the split's
    by_task = {t: np.unique(episode[task == t]) for t in np.unique(task)}
    rows = {e: np.flatnonzero(episode == e) for e in np.unique(episode)}  # episode -> its frames
    draws = {name: [] for name in preds}
    for _ in range(n_boot):
        idx = np.concatenate([rows[e] for t, eps in by_task.items() for e in rng.choice(eps, len(eps))])
        y = {q: targets[q][idx] for q in QUANTITIES}
        for name, p in preds.items():
            draws[name].append(within_task_mean_r2(y, {q: p[q][idx] for q in QUANTITIES}, task[idx], min_std))
    out = {}
    for name, d in draws.items():
        d, ref = np.asarray(d), np.asarray(draws[reference])
        out[name] = {"r2": tuple(np.nanpercentile(d, [2.5, 97.5])), "diff": tuple(np.nanpercentile(d - ref, [2.5, 97.5]))}
    return out


@dataclass
class ProbeResult:
    rows: list[ProbeRow]
    markdown: str
    paths: dict[str, Path]
    tasks: list[str]
    seconds_per_frame_render: float
    seconds_per_frame_encode: dict[str, float]

    def lines(self) -> list[str]:
        """What ``mov3d probe`` prints: the table, the seconds per frame, the files."""
        return [self.markdown, f"seconds per frame: {self.seconds_per_frame_render:.2f} s rendering; encoding "
                + ", ".join(f"{k} {v:.3f} s" for k, v in self.seconds_per_frame_encode.items()),
                f"tables: {self.paths['csv']}, {self.paths['md']}; figure: {self.paths['png']}"]


def run_probe(encoders: dict[str, str], out: Path, tasks: list[str] | None = None, episodes: int | None = None,
              frames_per_episode: int | None = None, test_episodes: int | None = None, seed: int | None = None,
              lambdas=None, cv_folds: int | None = None, progress=None, sim: str = "metaworld") -> ProbeResult:
    """The probe of every encoder in ``encoders`` (``{name: spec}``, see ``load_probe_encoder``) on the same
    frames of simulator ``sim``; writes ``out/probe.csv``, ``out/probe.md`` and ``out/probe.png``. ``None``
    settings take base.toml's ``[probe]`` values; ``episodes`` and ``test_episodes`` are per task."""
    from mov3d.config import base_default

    def setting(value, key):
        return base_default(f"probe.{key}") if value is None else value

    tasks = list(setting(tasks, "tasks"))
    episodes, k = int(setting(episodes, "episodes")), int(setting(frames_per_episode, "frames_per_episode"))
    n_test, seed = int(setting(test_episodes, "test_episodes")), int(setting(seed, "seed"))
    lambdas, cv_folds = [float(v) for v in setting(lambdas, "lambdas")], int(setting(cv_folds, "cv_folds"))
    if not tasks:
        raise Mov3dError(f"--tasks: give at least one {sim} task")
    if episodes < 2 or not 1 <= n_test < episodes or k < 1:
        raise Mov3dError(f"--episodes {episodes} / --test-episodes {n_test} / --frames-per-episode {k}: need "
                         f"1 <= test episodes < episodes and at least one frame per episode")
    if not lambdas or min(lambdas) <= 0:
        raise Mov3dError("probe.lambdas: a non-empty list of positive penalties")
    bounds = None  # each simulator's workspace (Meta-World: the recipe's policy.bounds)
    views, size = tuple(base_default("policy.views")), int(base_default("policy.img_size"))
    loaded = {name: load_probe_encoder(spec) for name, spec in encoders.items()}  # fail before any rendering
    for name, enc in loaded.items():
        log.info("probe: encoder %s: %s, width %d, depth %d, %s", name, encoders[name], enc.cfg.embed_dim,
                 enc.cfg.depth, "hyperbolic (tangent-space features)" if enc.cfg.hyperbolic else "Euclidean")
    if progress is not None:
        progress.set_total(len(tasks) * episodes * k)
    data = collect_scenes(tasks, episodes, k, seed, loaded, bounds, views, size, progress, sim_name=sim)
    test = split_episodes(data.episode, data.task, n_test, seed)
    rows, preds = [], {}
    for name in encoders:
        preds[name] = {}
        rows += probe_features(name, data.features[name], data.targets, data.episode, data.task, test, lambdas,
                               cv_folds, seed, predictions=preds[name])
    n = len(data.episode)
    reference = next(iter(encoders))
    held = {q: data.targets[q][test] for q in QUANTITIES}
    boot = bootstrap_within_task(held, preds, data.task[test], data.episode[test], reference, seed=seed)
    point = {name: within_task_mean_r2(held, preds[name], data.task[test]) for name in encoders}
    meta = {"tasks": tasks, "seed": seed, "frames_per_episode": k, "cv_folds": cv_folds, "lambdas": lambdas,
            "bootstrap": {"reference": reference, "n": 1000, "point": point, "intervals": boot}}
    paths = write_probe(rows, Path(out), meta)
    return ProbeResult(rows, paths["md"].read_text(), paths, tasks, data.seconds_render / max(n, 1),
                       {m: s / max(n, 1) for m, s in data.seconds_encode.items()})


# ---------------------------------------------------------------------------------------------- outputs


CSV_FIELDS = ("encoder", "quantity", "coord", "r2", "r2_within_task", "lambda", "cv_r2", "n_train_frames",
              "n_test_frames", "train_episodes", "test_episodes", "features")


def _num(v: float, fmt: str) -> str:
    return "nan" if not math.isfinite(v) else format(v, fmt)


def probe_csv(rows: list[ProbeRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for r in rows:
        w.writerow([r.encoder, r.quantity, r.coord, _num(r.r2, ".4f"), _num(r.r2_within_task, ".4f"), f"{r.lam:g}",
                    _num(r.cv_r2, ".4f"), r.n_train, r.n_test, r.train_episodes, r.test_episodes, r.features])
    return buf.getvalue()


def probe_markdown(rows: list[ProbeRow], meta: dict) -> str:
    """Rows encoders, columns quantities (R^2 to 2 decimals), pooled and within task, with the split stated."""
    enc = list(dict.fromkeys(r.encoder for r in rows))
    means = {(r.encoder, r.quantity): r for r in rows if r.coord == "mean"}
    first = rows[0]
    lines = [f"Linear probe (ridge on frozen features, R² on held-out episodes; 1 = read perfectly, 0 = no better "
             f"than the held-out mean). Tasks: {', '.join(meta['tasks'])}. Train: {first.train_episodes} episodes "
             f"({first.n_train} frames); test: {first.test_episodes} held-out episodes ({first.n_test} frames); "
             f"{meta['frames_per_episode']} frames per episode along the expert's trajectory; seed {meta['seed']}; "
             f"λ by {meta['cv_folds']}-fold CV over training episodes.", ""]

    def table(title: str, attr: str) -> None:
        lines.extend([f"**{title}**", "", "| encoder | " + " | ".join(QUANTITIES) + " | mean |",
                      "|---|" + "---:|" * (len(QUANTITIES) + 1)])
        for e in enc:
            vals = [getattr(means[(e, q)], attr) for q in QUANTITIES]
            cells = [_num(v, ".2f").replace("nan", "n/a") for v in (*vals, nanmean(vals))]
            lines.append(f"| {e} | " + " | ".join(cells) + " |")
        lines.append("")

    table("R², tasks pooled", "r2")
    table("R² within task (SS_tot around each task's held-out mean)", "r2_within_task")
    b = meta.get("bootstrap")
    if b:
        ref = b["reference"]
        lines.extend([f"**Within-task mean R² with 95 % bootstrap intervals** ({b['n']} resamples of the held-out "
                      f"episodes within each task; the difference from {ref} on the same resamples, so it is paired: an "
                      f"interval that excludes 0 is a difference the held-out episodes resolve)", "",
                      f"| encoder | mean R² within task [95 %] | − {ref} [95 %] |", "|---|---|---|"])
        for e in enc:
            lo, hi = b["intervals"][e]["r2"]
            dlo, dhi = b["intervals"][e]["diff"]
            d = b["point"][e] - b["point"][ref]
            diff = "–" if e == ref else f"{d:+.2f} [{dlo:+.2f}, {dhi:+.2f}]"
            lines.append(f"| {e} | {b['point'][e]:.2f} [{lo:.2f}, {hi:.2f}] | {diff} |")
        lines.append("")
    if any(not (math.isfinite(r.r2) and math.isfinite(r.r2_within_task)) for r in rows):
        lines.extend([f"A coordinate whose spread among the held-out frames is below {MIN_STD_M * 1000:g} mm (a button's "
                      f"height; within a task, whatever the task fixes) is not scored and is left out of its quantity's "
                      f"mean (probe.csv: every coordinate); n/a: no coordinate of the quantity is scored.", ""])
    return "\n".join(lines)


def curve_points(rows: list[ProbeRow], attr: str = "r2") -> dict[str, dict[str, list[tuple[int, float]]]]:
    """Encoders named ``FAMILY@STEP``: {family: {quantity: [(step, R^2), ...] sorted by step}}."""
    out: dict[str, dict[str, list]] = {}
    for r in rows:
        fam, sep, step = r.encoder.rpartition("@")
        if r.coord != "mean" or not sep or not step.isdigit():
            continue
        out.setdefault(fam, {}).setdefault(r.quantity, []).append((int(step), getattr(r, attr)))
    return {f: {q: sorted(v) for q, v in d.items()} for f, d in out.items()}


def probe_png(rows: list[ProbeRow]) -> bytes:
    """Bars per encoder x quantity (R², pooled); with ``X@STEP`` encoders also R² against the step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    enc = list(dict.fromkeys(r.encoder for r in rows))
    means = {(r.encoder, r.quantity): r.r2 for r in rows if r.coord == "mean"}
    curves = curve_points(rows)
    fig, axes = plt.subplots(1, 2 if curves else 1, figsize=(12 if curves else 7, 5), squeeze=False)
    ax = axes[0, 0]
    w = 0.8 / len(enc)
    for i, e in enumerate(enc):
        ax.bar(np.arange(len(QUANTITIES)) + (i - (len(enc) - 1) / 2) * w,
               [np.nan_to_num(means[(e, q)]) for q in QUANTITIES], w, label=e)
    ax.set_xticks(np.arange(len(QUANTITIES)), QUANTITIES)
    ax.set_ylabel("R² (held-out episodes)")
    ax.set_ylim(max(-1.0, min(0.0, min(np.nan_to_num(list(means.values()))))) - 0.05, 1.05)  # below -1: cut off
    ax.axhline(0, color="k", lw=0.5)
    ax.set_title("linear probe: position read from frozen features")
    ax.legend(fontsize=7, ncol=2 if len(enc) > 6 else 1, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    if curves:
        ax = axes[0, 1]
        for fam, by_q in curves.items():
            for q, pts in by_q.items():
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=f"{fam}: {q}")
        ax.set_xlabel("pretraining step")
        ax.set_ylabel("R² (held-out episodes)")
        ax.set_title("over pretraining checkpoints")
        ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def write_probe(rows: list[ProbeRow], out: Path, meta: dict) -> dict[str, Path]:
    """``out/probe.csv``, ``out/probe.md``, ``out/probe.png``, each written atomically."""
    paths = {"csv": out / "probe.csv", "md": out / "probe.md", "png": out / "probe.png"}
    atomic_write_bytes(paths["csv"], probe_csv(rows).encode())
    atomic_write_bytes(paths["md"], probe_markdown(rows, meta).encode())
    atomic_write_bytes(paths["png"], probe_png(rows))
    return paths
