"""``mov3d demos generate``: a simulator's scripted experts -> successful episodes -> keyframes -> RLBench-like folders.

Per episode, on any simulator of ``mov3d.sim`` (``--sim``): run the task's scripted expert from the seeded reset
until success (``mov3d.sim.episodes.rollout_expert``; unsuccessful episodes are discarded and another seed is
tried); its keyframes are the waypoints the expert declares, else they are found on the recorded trajectory by the
keyframe rule (gripper changes, end-effector pauses, the success step: ``mov3d.demos.keyframes``); replay the same
actions from the same reset and render the cameras only at the initial state and at each keyframe. Stored per
frame: every camera's RGB-D and parameters, the gripper pose (position and orientation, x y z w; Meta-World's Sawyer
keeps a fixed orientation, stored as the identity quaternion) and gripper state, and the task. An episode folder
that already has its ``meta.json`` is complete and skipped, so the command is resumable.

``--as-bags AS_BAGS`` also writes every episode as a robot would record it: ``AS_BAGS/<task>/episode<N>/``, a ROS 2
MCAP bag (``mov3d.demos.bagfile``) of the episode replayed from its reset with one camera frame per simulator step at
30 Hz: frame 0 (stamp t0) is the state after reset, frame k (t0 + k/30 s) the state after step k-1. Topics are
realsense2_camera's defaults: camera_info (``K`` from ``geometry.camera_to_ros``), colour rgb8, aligned depth 16UC1
millimetres (depth outside the camera's near/far is 0, no reading); ``/tf_static`` ``base_link -> camera_link`` (the
camera's pose; camera_link x forward, y left, z up) and ``camera_link -> camera_color_optical_frame`` (the driver's
fixed rotation, ``geometry.T_LINK_OPTICAL``); ``/tf`` ``base_link -> tool0`` at every frame (``sim.ee_pos`` and
``sim.ee_quat``, as the native episodes store them: Meta-World's identity rotation); ``/joint_states`` one joint ``gripper_finger_joint``, 0.04 m open / 0.0
closed, from the commanded gripper state the native episodes store. The simulator's world frame is ``base_link``. So
``mov3d demos import`` of the bag with default options finds the native episode's keyframes. A bag is written to a
temporary folder and renamed when complete; a native episode without its bag is replayed from the episode seed in
its ``meta.json`` (resumable).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.demos.format import Episode, Frame, write_episode
from mov3d.demos.keyframes import rule_options
from mov3d.geometry import camera_to_ros
from mov3d.sim.base import DEMO_SEEDS, camera_dicts, robot_state
from mov3d.sim.episodes import rollout_expert, rollout_keyframes

log = logging.getLogger(__name__)

MAX_ATTEMPTS = 20  # expert rollouts tried per episode before a task is given up
SEEDS_PER_EPISODE = 1000  # episode k tries the seeds 1000 k + attempt
BAG_RATE_HZ = 30  # --as-bags: one camera frame per simulator step, stamped at this rate
BAG_T0_NS = 1_700_000_000 * 10**9  # --as-bags: frame 0's stamp (fixed: the same episode gives the same bag)
GRIPPER_JOINT = "gripper_finger_joint"  # --as-bags: /joint_states' one joint
GRIPPER_OPEN_M, GRIPPER_CLOSED_M = 0.04, 0.0  # its position, open / closed (a Franka-like finger: grows as it opens)


def episode_dir(out: Path, task: str, n: int) -> Path:
    from mov3d.demos.format import episode_dir as layout  # the episode layout's one home

    return layout(out, task, n)


def bag_dir(as_bags: Path, task: str, n: int) -> Path:
    return Path(as_bags) / task / f"episode{n}"


def write_bag(sim, episode_seed: int, actions, grip, folder: Path, camera: int = 0) -> None:
    """Replay ``actions`` from ``sim.reset(episode_seed)`` into the ROS 2 MCAP bag ``folder`` (module docstring):
    frame k = the state after step k-1 (frame 0: after reset), stamped ``BAG_T0_NS + k / BAG_RATE_HZ`` s; ``grip[t]``
    (1 open / 0 closed) the commanded gripper state after step t; ``camera`` the index of the camera in ``sim``."""
    import os
    import shutil
    import tempfile

    from mov3d.demos.bagfile import CAMERA_FRAME, CAMERA_LINK, RecordingWriter
    from mov3d.geometry import T_LINK_OPTICAL, camera_to_ros, invert, make_transform

    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=folder.parent))
    try:
        with RecordingWriter(tmp / folder.name, "mcap") as w:
            sim.reset(episode_seed)
            for k in range(len(actions) + 1):
                if k > 0:
                    sim.step(actions[k - 1])
                stamp = BAG_T0_NS + (k * 10**9) // BAG_RATE_HZ
                f = sim.observe()[camera]
                K_ros, T_base_optical = camera_to_ros(f.intrinsics, f.extrinsics)
                if k == 0:
                    w.tf(stamp, "base_link", CAMERA_LINK, T_base_optical @ invert(T_LINK_OPTICAL), static=True)
                    w.tf(stamp, CAMERA_LINK, CAMERA_FRAME, T_LINK_OPTICAL, static=True)
                h, wd = f.depth.shape
                w.camera_info(stamp, K_ros, wd, h)
                w.color(stamp, f.rgb, "rgb8")
                depth = np.where((f.depth > sim.near) & (f.depth < sim.far), f.depth, 0.0)  # 0: no reading
                w.depth(stamp, depth, "16UC1")
                w.tf(stamp, "base_link", "tool0", make_transform(sim.ee_pos, sim.ee_quat))
                is_open = 1.0 if k == 0 else grip[k - 1]
                w.joint_state(stamp, [GRIPPER_JOINT], [GRIPPER_OPEN_M if is_open > 0.5 else GRIPPER_CLOSED_M])
        os.replace(tmp / folder.name, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def frame_from(sim, step: int, gripper_open: float, frames=None) -> Frame:
    """The simulator's current state as a stored frame: every camera, the end effector's pose (x y z, qx qy qz qw).
    ``frames``: the cameras already observed at this state (None: observe them)."""
    cams = camera_dicts(sim.observe() if frames is None else frames, sim.near, sim.far)
    pose = np.r_[sim.ee_pos, sim.ee_quat]
    return Frame(cams, pose, gripper_open, step)


# -- --as-lerobot: every control step into a LeRobotDataset (mov3d.demos.lerobot) --------------------------------

@dataclass(frozen=True)
class LeRobotExport:
    """What ``--as-lerobot`` writes of each frame: ``cameras`` (None: every camera of the episodes), each at ``size``
    pixels (None: as rendered; else resized by area, the intrinsics scaled with it), with its depth or not."""

    cameras: tuple | None = None
    size: int | None = None
    depth: bool = True

    def scale_K(self, K_ros: np.ndarray, height: int, width: int) -> np.ndarray:
        """camera_info K of the image resized to ``size``: f' = s f, c' = s (c + 0.5) - 0.5 (pixel centres at
        integers)."""
        if self.size is None:
            return K_ros
        sx, sy = self.size / width, self.size / height
        return np.array([[K_ros[0, 0] * sx, 0.0, sx * (K_ros[0, 2] + 0.5) - 0.5],
                         [0.0, K_ros[1, 1] * sy, sy * (K_ros[1, 2] + 0.5) - 0.5], [0.0, 0.0, 1.0]])

    def image(self, a: np.ndarray) -> np.ndarray:
        from mov3d.demos.lerobot.layout import resize_rgb

        return resize_rgb(a, self.size)

    def depth_image(self, d: np.ndarray) -> np.ndarray:
        from mov3d.demos.lerobot.layout import resize_depth

        return resize_depth(d, self.size)


def lerobot_writer(sim, root: Path, seed: int, export: LeRobotExport = LeRobotExport()):
    """The LeRobotDataset ``root`` for ``sim``'s cameras (calibrated from one observation after a reset: the scene
    cameras are fixed), its state (``layout.state_names``: pose, gripper opening, the arm's joints) and action."""
    from mov3d.demos.lerobot.layout import CameraSpec, state_names
    from mov3d.demos.lerobot.writer import LeRobotWriter
    from mov3d.errors import Mov3dError

    sim.reset(DEMO_SEEDS[0])
    frames = {f.name: f for f in sim.observe()}
    names = list(frames) if export.cameras is None else list(export.cameras)
    unknown = [c for c in names if c not in frames]
    if unknown:
        raise Mov3dError(f"--lerobot-cameras {','.join(unknown)}: the episodes' cameras are {', '.join(frames)}")
    specs = []
    for name in names:
        f = frames[name]
        K_ros, T_base_optical = camera_to_ros(f.intrinsics, f.extrinsics)
        h, w = (f.depth.shape if export.size is None else (export.size, export.size))
        specs.append(CameraSpec(name, h, w, export.scale_K(K_ros, *f.depth.shape), T_base_optical))
    joints = sim.joint_positions
    return LeRobotWriter(root, int(round(sim.control_hz)), specs, state_names(0 if joints is None else len(joints)),
                         list(sim.action_names), robot_type=sim.robot_type, frame=f"{sim.sim_name} world",
                         sidecar={"sim": sim.sim_name, "seed": int(seed), "cameras_near_far": [sim.near, sim.far],
                                  "gripper": {"feature": "action", "element": "gripper", "closes_increasing": True}},
                         depth=export.depth)


def lerobot_frame(sim, frames, writer, export: LeRobotExport = LeRobotExport()) -> tuple[dict, dict, np.ndarray]:
    """The observation of one LeRobot frame: per camera RGB and depth (0 outside the cameras' near/far: no
    reading), and ``observation.state``. Refuses a camera whose calibration is not the dataset's."""
    from mov3d.demos.lerobot.layout import camera_key

    rgb, depth = {}, {}
    for f in frames:
        if camera_key(f.name) not in writer.features:
            continue
        info = writer.features[camera_key(f.name)]["info"]
        _, T = camera_to_ros(f.intrinsics, f.extrinsics)
        if not np.allclose(T, info["camera.extrinsics"], atol=1e-9):
            from mov3d.errors import Mov3dError

            raise Mov3dError(f"--as-lerobot: camera {f.name} of {sim.name} is not where the dataset's calibration says "
                             f"(one calibration per camera per dataset): write this task to another folder")
        rgb[f.name] = export.image(f.rgb)
        if export.depth:
            d = np.where((f.depth > sim.near) & (f.depth < sim.far), f.depth, 0.0).astype(np.float32)
            depth[f.name] = export.depth_image(d)
    return rgb, depth, robot_state(sim)


def replay_episode(env, episode_seed: int, r, keys: list, lerobot=None,
                   export: LeRobotExport = LeRobotExport()) -> list[Frame]:
    """Replay rollout ``r`` from ``env.reset(episode_seed)`` -> the native episode's frames (the initial state, then
    the state after each keyframe step); with ``lerobot`` (an ``EpisodeWriter`` and its dataset), also every state
    as a LeRobot frame: frame k the state after step k-1 (frame 0: after reset) with the action commanded at it,
    the last (after the last step) with the simulator's hold action (nothing was commanded there)."""
    env.reset(episode_seed)
    obs = env.observe()
    frames = [frame_from(env, -1, 1.0, obs)]
    T = len(r.actions)
    if lerobot is not None:
        ep, writer = lerobot
        ep.add(*lerobot_frame(env, obs, writer, export), r.actions[0])
    for t, a in enumerate(r.actions):
        env.step(a)
        if t in keys or lerobot is not None:
            obs = env.observe()
        if t in keys:
            frames.append(frame_from(env, t, r.grip[t], obs))
        if lerobot is not None:
            nxt = r.actions[t + 1] if t + 1 < T else env.hold_action(bool(r.grip[t] > 0.5))
            ep.add(*lerobot_frame(env, obs, writer, export), nxt)
    return frames


def lerobot_meta(sim: str, seed: int, episode_seed: int, r, keys: list) -> dict:
    """The sidecar's entry of one episode: its seeds and the frames of its keyframes (step t is frame t + 1)."""
    return {"sim": sim, "seed": int(seed), "episode_seed": int(episode_seed),
            "keyframe_frames": [int(k) + 1 for k in keys],
            "success_frame": None if r.success is None else int(r.success) + 1}


@dataclass
class GenerateSummary:
    episodes: dict = field(default_factory=dict)  # task -> kept
    skipped: int = 0
    discarded: int = 0
    keyframes: dict = field(default_factory=dict)  # task -> mean keyframes per episode
    bags: int = 0  # --as-bags: bags written by this run
    bags_dir: Path | None = None
    rule_ignored: bool = False  # --keyframes was given for experts that declare their own waypoints (warned once)
    lerobot_dir: Path | None = None  # --as-lerobot
    lerobot_episodes: int = 0  # LeRobot episodes written by this run
    lerobot_totals: dict = field(default_factory=dict)  # the dataset's episodes, frames, tasks

    def lines(self, out: Path) -> list[str]:
        """What ``mov3d demos generate`` prints: episodes and keyframes per task, what was skipped, bags written."""
        return ([f"{t}: {n} episodes, {self.keyframes[t]:.1f} keyframes each" for t, n in self.episodes.items()]
                + [f"{self.skipped} already present, {self.discarded} unsuccessful expert runs discarded; demos in {out}"]
                + ([f"{self.bags} ROS 2 bags written in {self.bags_dir}"] if self.bags_dir is not None else [])
                + ([f"LeRobotDataset {self.lerobot_dir}: {self.lerobot_episodes} episodes written by this run; "
                    f"{self.lerobot_totals.get('episodes', 0)} episodes, {self.lerobot_totals.get('frames', 0)} frames "
                    f"in all"] if self.lerobot_dir is not None else [])
                + (["warning: --keyframes was ignored: these experts declare their waypoints as the keyframes"]
                   if self.rule_ignored else []))


def generate_demos(tasks: list[str] | None, episodes: int | None, out: Path, seed: int | None = None, cameras=None,
                   size: int = 224, progress=None, as_bags: Path | None = None,
                   bag_camera: str | None = None, keyframes: str | None = None,
                   sim: str = "metaworld", as_lerobot: Path | None = None,
                   lerobot_export: LeRobotExport = LeRobotExport()) -> GenerateSummary:
    """``episodes`` successful expert episodes of every task in ``tasks`` of simulator ``sim`` under ``out``
    (resumable: complete episode folders are kept). None for ``tasks``, ``episodes``, ``seed``: the recipe's
    ``demonstrations.*`` (``tasks``: the simulator's default tasks, ``mov3d.sim.default_tasks``).
    ``as_bags``: also write each episode as a ROS 2 bag under ``as_bags`` (module docstring), seen by
    ``bag_camera`` (None: the first camera). ``keyframes``: the keyframe rule (``mov3d.demos.keyframes.KEYFRAME_RULES``;
    None: the recipe's ``demonstrations.keyframes``, ``pause``); an episode records the rule it was keyed by.
    ``as_lerobot``: also write every control step of every episode into the LeRobotDataset ``as_lerobot``
    (module docstring), of ``lerobot_export``'s cameras, size and depth."""
    from mov3d.config import base_default
    from mov3d.sim import default_cameras, default_tasks, make_task

    tasks = default_tasks(sim) if tasks is None else tasks
    episodes = base_default("demonstrations.episodes") if episodes is None else episodes
    seed = base_default("demonstrations.seed") if seed is None else seed
    rule_given = keyframes is not None
    keyframes = base_default("demonstrations.keyframes") if keyframes is None else keyframes
    rule_options(keyframes)  # an unknown rule: one line before any work

    if episodes > (DEMO_SEEDS[1] - DEMO_SEEDS[0]) // SEEDS_PER_EPISODE:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"--episodes {episodes}: at most {(DEMO_SEEDS[1] - DEMO_SEEDS[0]) // SEEDS_PER_EPISODE} per task "
                         f"(demonstration seeds stay in [{DEMO_SEEDS[0]:,}, {DEMO_SEEDS[1]:,}), disjoint from evaluation's)")
    s = GenerateSummary(bags_dir=None if as_bags is None else Path(as_bags),
                        lerobot_dir=None if as_lerobot is None else Path(as_lerobot))
    cameras = tuple(cameras or default_cameras(sim))
    bag_cam = bag_camera or cameras[0]
    if progress is not None:
        progress.set_total(len(tasks) * episodes)
    writer = None
    for task in tasks:
        env = make_task(sim, task, seed, cameras, size)
        try:
            bag_sim = None if as_bags is None else _bag_sim(env, bag_cam)  # renders the bag camera only
            if as_lerobot is not None and writer is None:
                writer = lerobot_writer(env, Path(as_lerobot), seed, lerobot_export)
        except Exception:
            env.close()
            raise
        write_frame_record(out, task, env)
        kept, nkeys = 0, []
        while kept < episodes:
            folder = episode_dir(out, task, kept)
            if (folder / "meta.json").exists():
                import json

                meta = json.loads((folder / "meta.json").read_text())
                nkeys.append(len(meta.get("keyframe_steps", ())))  # the summary counts every episode, kept ones too
                missing_bag = as_bags is not None and not bag_dir(as_bags, task, kept).exists()
                missing_lerobot = writer is not None and not writer.has(task, kept)
                if missing_bag or missing_lerobot:
                    episode_seed = meta["episode_seed"]
                    r = rollout_expert(env, episode_seed)  # deterministic: the stored episode
                    if missing_bag:
                        write_bag(bag_sim, episode_seed, r.actions, r.grip, bag_dir(as_bags, task, kept))
                        s.bags += 1
                    if missing_lerobot:
                        keys = list(meta["keyframe_steps"])
                        with writer.episode(task, kept, len(r.actions) + 1, describe(env, task),
                                            lerobot_meta(sim, seed, episode_seed, r, keys)) as ep:
                            replay_episode(env, episode_seed, r, keys, (ep, writer), lerobot_export)
                        s.lerobot_episodes += 1
                kept += 1
                s.skipped += 1
                if progress is not None:
                    progress.update(1)
                continue
            # deterministic and resumable: episode k tries seeds 1000 k, 1000 k + 1, ... and keeps the first success
            for attempt in range(MAX_ATTEMPTS):
                episode_seed = DEMO_SEEDS[0] + SEEDS_PER_EPISODE * kept + attempt
                r = rollout_expert(env, episode_seed)
                if r.success is not None:
                    break
                s.discarded += 1
            else:
                log.warning("%s: the expert failed %d times for episode %d; stopping at %d episodes", task,
                            MAX_ATTEMPTS, kept, kept)
                break
            keys = rollout_keyframes(r, keyframes)  # the expert's waypoints, or gripper changes, pauses, the last step
            if r.keyframes is not None and rule_given and not s.rule_ignored:
                s.rule_ignored = True
                log.warning("--keyframes %s does not apply to --sim %s: its experts declare their waypoints, which are "
                            "the keyframes (meta.json keyframe_rule: expert-waypoints)", keyframes, sim)
            if writer is not None and not writer.has(task, kept):
                with writer.episode(task, kept, len(r.actions) + 1, describe(env, task),
                                    lerobot_meta(sim, seed, episode_seed, r, keys)) as ep:
                    frames = replay_episode(env, episode_seed, r, keys, (ep, writer), lerobot_export)
                s.lerobot_episodes += 1
            else:
                frames = replay_episode(env, episode_seed, r, keys)
            rule_meta = ({"keyframe_rule": "expert-waypoints"} if r.keyframes is not None else
                         {} if keyframes == "pause" else {"keyframe_rule": keyframes})
            write_episode(folder, Episode(task, frames, list(range(1, len(frames))), describe(env, task),
                                          {"seed": seed, "episode_seed": episode_seed, "success_step": r.success,
                                           "keyframe_steps": keys, "sim": sim, **rule_meta}))
            if as_bags is not None and not bag_dir(as_bags, task, kept).exists():
                write_bag(bag_sim, episode_seed, r.actions, r.grip, bag_dir(as_bags, task, kept))
                s.bags += 1
            nkeys.append(len(keys))
            kept += 1
            if progress is not None:
                progress.update(1)
        if bag_sim is not None and bag_sim is not env:
            bag_sim.close()
        env.close()
        s.episodes[task] = kept
        s.keyframes[task] = float(np.mean(nkeys)) if nkeys else 0.0
    if writer is not None:
        s.lerobot_totals = writer.finalize()
    return s


def write_frame_record(out: Path, task: str, sim) -> None:
    """``OUT/<task>/frame.json``: the frame the task's episodes are in (``sim.frame``) and the robot base's pose in
    it (``sim.base_pose``, x y z qx qy qz qw), read by ``read_episode`` into each episode's meta (``frame``,
    ``robot_base_pose``). Beside the episodes, not in them: the episodes' bytes (their fingerprint) stay as they
    were."""
    import json

    from mov3d.demos.format import frame_record_path
    from mov3d.store.atomic import replace_if_changed

    sim.reset(DEMO_SEEDS[0])  # the base's pose after a reset (a fresh model's poses are not computed yet)
    doc = {"sim": sim.sim_name, "frame": sim.frame, "robot_base_pose": [round(float(v), 6) for v in sim.base_pose]}
    replace_if_changed(frame_record_path(out, task), (json.dumps(doc, indent=1) + "\n").encode())


def describe(sim, task: str) -> str:
    """The task's description stored with its episodes: the simulator's ``descriptions``, else the task name."""
    return sim.descriptions.get(task, task)


def _bag_sim(sim, camera: str):
    """``sim`` when ``camera`` is its only camera, else a simulator of the same task rendering only ``camera`` (the
    same seeded episodes as every instance of the task)."""
    from mov3d.sim import make_task

    if sim.cameras == (camera,):
        return sim
    from mov3d.errors import Mov3dError

    try:
        return make_task(sim.sim_name, sim.name, sim.seed, (camera,), sim.size)
    except (ValueError, Mov3dError) as e:  # an unknown camera
        raise Mov3dError(f"--bag-camera {camera}: {e}") from None
