"""Keyframes on recorded rests: how many the rule finds before and after one keyframe per rest
(``mov3d.demos.keyframes``: stage 1 alone, ``rest_radius=None``, is the rule as it was before rests were handled).

Synthetic demonstrations as an arm records them at 30 Hz: at rest at the start pose for 0.5 s, then ``--waypoints``
random waypoints (up to 15 cm apart per axis), reached along minimum-jerk profiles at about 15 cm/s, resting at each
for the given time, every position with jitter (Gaussian, sigma per axis, or uniform, amplitude per axis), keyed as
``mov3d demos import`` keys a recording (frames 1.. are the steps; frame 0 is the initial observation). Per rest length
and jitter, over ``--trials`` recordings: keyframes before and after (mean [min-max]), keyframes within 5 mm of the
start pose, the share of keyframe transitions that move the arm less than 1 mm, and the largest distance from a
waypoint to its nearest keyframe (after).

``--metaworld``: stage 2 on every Meta-World expert trajectory the committed experiments were keyed by — the
demonstrations of the policy experiment and its task-choice pilot (20 tasks x 20, demonstration seeds), the robot
experiment's (pick-place-wall-v3, peg-insert-side-v3 x 50), and the keyframe replays' evaluation episodes (20 tasks x
25; the keyframe-rule comparison's episodes 0-7 and 100-119) — by the pause and the via rule: the number whose keyframes
differ from stage 1's (0 means the committed demonstrations and replays keep their keyframes).

``--bags N``: the sim-bag round trip under the rule: N episodes of reach-v3 and pick-place-v3 (pause) and of
peg-insert-side-v3 and pick-place-wall-v3 (via, as the robot experiment keys them) generated with ``--as-bags``
(corner camera, 32 px), the bags imported with the same rule: how many episodes get their native keyframes.

Usage: python benchmarks/keyframe_rests.py [--trials 20] [--waypoints 6]
       OMP_NUM_THREADS=1 python benchmarks/keyframe_rests.py --metaworld      # about 2 minutes on one core
       OMP_NUM_THREADS=1 python benchmarks/keyframe_rests.py --bags 3         # about 3 minutes
"""

from __future__ import annotations

import argparse

import numpy as np

from mov3d.demos.keyframes import keyframe_indices, rule_options

HZ = 30
START = np.array([0.4, 0.0, 0.3])
JITTERS = [("normal", 1e-7), ("normal", 1e-5), ("normal", 1e-4), ("normal", 2e-4), ("normal", 5e-4),
           ("uniform", 5e-4)]
RESTS = [(0.3, 0.6), (1.0, 1.0), (3.0, 3.0), (10.0, 10.0)]
PILOT_TASKS = ("reach-v3 button-press-v3 drawer-open-v3 pick-place-v3 button-press-topdown-v3 door-open-v3 "
               "window-open-v3 plate-slide-v3 drawer-close-v3 handle-press-v3 coffee-button-v3 window-close-v3 "
               "door-close-v3 faucet-open-v3 button-press-wall-v3 reach-wall-v3 handle-press-side-v3 door-lock-v3 "
               "faucet-close-v3 lever-pull-v3").split()  # the Makefile's EXP_PILOT_GROUPS (EXP_TASKS among them)


def recording(rng, waypoints: int, rest_s, jitter) -> tuple[np.ndarray, np.ndarray]:
    """(positions [T, 3], the waypoints [N, 3]) of one synthetic demonstration (module docstring)."""
    ways = [START]
    for _ in range(waypoints):
        ways.append(ways[-1] + rng.uniform(-0.15, 0.15, 3) * [1.0, 1.0, 0.6])
    parts = [np.repeat(START[None], HZ // 2, 0)]
    for a, b in zip(ways, ways[1:]):
        n = max(8, int(HZ * np.linalg.norm(b - a) / 0.15 * 1.2))
        u = np.linspace(0.0, 1.0, n + 1)[1:, None]
        parts.append(a + (b - a) * (10 * u**3 - 15 * u**4 + 6 * u**5))  # minimum jerk
        parts.append(np.repeat(b[None], max(1, int(round(rng.uniform(*rest_s) * HZ))), 0))
    pos = np.concatenate(parts)
    kind, size = jitter
    noise = rng.normal(0.0, size, pos.shape) if kind == "normal" else rng.uniform(-size, size, pos.shape)
    return pos + noise, np.array(ways[1:])


def synthetic(trials: int, waypoints: int) -> None:
    print(f"{waypoints} waypoints, {trials} recordings per row; before = stage 1 alone, after = one keyframe per rest")
    print("| rest | jitter per axis | keyframes before | after | at the start pose before / after "
          "| moves < 1 mm before / after | farthest waypoint from a keyframe (after) |")
    print("|---|---|---|---|---|---|---|")
    for rest_s in RESTS:
        for jitter in JITTERS:
            rng = np.random.default_rng(0)
            counts = {"before": [], "after": []}
            start = {"before": 0, "after": 0}
            short = {"before": [0, 0], "after": [0, 0]}
            far = 0.0
            for _ in range(trials):
                pos, ways = recording(rng, waypoints, rest_s, jitter)
                steps, grip = pos[1:], np.ones(len(pos) - 1)
                for name, radius in (("before", None), ("after", 0.003)):
                    keys = keyframe_indices(steps, grip, **({"rest_radius": None} if radius is None else {}))
                    counts[name].append(len(keys))
                    start[name] += int(sum(np.linalg.norm(steps[k] - pos[0]) < 0.005 for k in keys))
                    targets = np.vstack([pos[0], steps[keys]])
                    moves = np.linalg.norm(np.diff(targets, axis=0), axis=1)
                    short[name][0] += int((moves < 0.001).sum())
                    short[name][1] += len(moves)
                    if name == "after":
                        far = max(far, max(np.linalg.norm(steps[keys] - w, axis=1).min() for w in ways))
            rest = f"{rest_s[0]:g}-{rest_s[1]:g} s" if rest_s[0] != rest_s[1] else f"{rest_s[0]:g} s"
            jit = f"{'sigma' if jitter[0] == 'normal' else '+/-'} {1000 * jitter[1]:g} mm"
            cell = {k: f"{np.mean(v):.1f} [{min(v)}-{max(v)}]" for k, v in counts.items()}
            share = {k: f"{100 * a / max(b, 1):.0f} %" for k, (a, b) in short.items()}
            print(f"| {rest} | {jit} | {cell['before']} | {cell['after']} | {start['before']} / {start['after']} | "
                  f"{share['before']} / {share['after']} | {1000 * far:.1f} mm |")


def metaworld() -> None:
    from mov3d.sim import make_task
    from mov3d.sim.base import DEMO_SEEDS
    from mov3d.sim.episodes import EVAL_SEED_OFFSET, rollout_expert
    from mov3d.sim.generate import MAX_ATTEMPTS, SEEDS_PER_EPISODE

    plan = [(t, "demo", range(20)) for t in PILOT_TASKS] + [(t, "eval", range(25)) for t in PILOT_TASKS]
    plan += [(t, "demo", range(50)) for t in ("pick-place-wall-v3", "peg-insert-side-v3")]
    plan += [(t, "eval", range(8)) for t in ("pick-place-wall-v3", "peg-insert-side-v3")]
    plan += [(t, "eval", range(100, 120)) for t in ("peg-insert-side-v3", "pick-place-wall-v3", "pick-place-v3",
                                                    "reach-v3", "button-press-v3")]
    trajectories = differ = 0
    for task, kind, episodes in plan:
        sim = make_task("metaworld", task, 0, ("corner",), 32)
        for e in episodes:
            seeds = ([DEMO_SEEDS[0] + SEEDS_PER_EPISODE * e + a for a in range(MAX_ATTEMPTS)] if kind == "demo"
                     else [EVAL_SEED_OFFSET + e])
            for seed in seeds:  # as demos generate picks an episode's seed: the first successful one
                r = rollout_expert(sim, seed)
                ee, grip, success = r.ee, r.grip, r.success
                if success is not None:
                    break
            if success is None:
                continue
            trajectories += 1
            for rule in ("pause", "via"):
                o = rule_options(rule)
                if keyframe_indices(ee, grip, **o) != keyframe_indices(ee, grip, rest_radius=None, **o):
                    differ += 1
                    print(f"differs: {task} {kind} episode {e} (seed {seed}), rule {rule}")
        sim.close()
    print(f"{trajectories} expert trajectories x 2 rules: {differ} keyed differently by one keyframe per rest")


def bags(n: int) -> None:
    import json
    import tempfile
    from pathlib import Path

    from mov3d.demos.format import episode_dir
    from mov3d.demos.ros import ImportOptions, import_recordings
    from mov3d.sim.generate import generate_demos

    same = total = 0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for task, rule in (("reach-v3", "pause"), ("pick-place-v3", "pause"), ("peg-insert-side-v3", "via"),
                           ("pick-place-wall-v3", "via")):
            generate_demos([task], n, tmp / "native", cameras=("corner",), size=32, as_bags=tmp / "bags",
                           keyframes=rule)
            import_recordings(sorted((tmp / "bags" / task).glob("episode*")), tmp / "imported", task,
                              options=ImportOptions(keyframes=rule))
            for e in range(n):
                native, imported = (json.loads((episode_dir(tmp / d, task, e) / "meta.json").read_text())["keyframe_steps"]
                                    for d in ("native", "imported"))
                total += 1
                same += native == imported
                print(f"{task} episode {e} ({rule}): native {native}, imported {imported}")
    print(f"{same} of {total} episodes imported from their bags with their native keyframes")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--waypoints", type=int, default=6)
    ap.add_argument("--metaworld", action="store_true", help="check the committed experiments' expert trajectories")
    ap.add_argument("--bags", type=int, default=0, help="the sim-bag round trip with this many episodes per task")
    a = ap.parse_args()
    if a.metaworld:
        metaworld()
    elif a.bags:
        bags(a.bags)
    else:
        synthetic(a.trials, a.waypoints)


if __name__ == "__main__":
    main()
