"""The ``mov3d`` command line. Commands parse options and call library functions; nothing else.

Errors the user can fix are one line (``error: ...``, exit 2); anything unexpected is one line too,
with ``--debug`` showing the traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from mov3d import terminal as term
from mov3d.store import WorkDir
from mov3d.terminal import (ConfigOpt, ExecOpt, LimitOpt, RayAddrOpt, RebuildOpt, ResumeOpt, RootOpt, RunRebuildOpt,
                            SetOpt, SimOpt, StrictOpt, WorkersOpt, WorkOpt, cli, console, demos_cli, fetch_cli, guarded,
                            ingest_cli, train_cli)


# ------------------------------------------------------------------------------------------ ingest
@ingest_cli.command("scannet")
@guarded
def ingest_scannet(
    root: RootOpt = None,
    work: WorkOpt = None,
    partitions: Annotated[Optional[int], typer.Option("--partitions", min=1, help=f"Equal-count partitions per scan {term.base_help('sources.scannet.partitions')}.", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    limit: LimitOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """ScanNet v2 scans (sceneSSSS_RR/ with _vh_clean_2.ply + .txt): axis-aligned, cut into partitions."""
    term.run_ingest("scannet", work, config, sets, root, workers, limit, strict,
                {"sources.scannet.partitions": partitions}, executor, ray_address, rebuild)


@ingest_cli.command("toscene")
@guarded
def ingest_toscene(
    root: RootOpt = None,
    work: WorkOpt = None,
    variant: Annotated[Optional[str], typer.Option("--variant", help="vanilla, crowd, or auto (from the path) [default: auto].", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    limit: LimitOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """TO-Scene tabletop scenes (.npz with coordinates, colours, optional labels)."""
    term.run_ingest("toscene", work, config, sets, root, workers, limit, strict, {"sources.toscene.variant": variant},
                executor, ray_address, rebuild)


@ingest_cli.command("objaverse")
@guarded
def ingest_objaverse(
    root: RootOpt = None,
    work: WorkOpt = None,
    annotations: Annotated[Optional[Path], typer.Option("--annotations", help="Objaverse-XL annotations (.parquet or .json).", show_default=False)] = None,
    points: Annotated[Optional[int], typer.Option("--points", min=1, help=f"Surface samples per object {term.base_help('sources.objaverse.points')}.", show_default=False)] = None,
    license: Annotated[Optional[list[str]], typer.Option("--license", help="Ingest only these licences (repeatable or comma-separated).", show_default=False)] = None,
    up_axis: Annotated[Optional[str], typer.Option("--up-axis", help="Force the up axis (x, y or z) for every file [default: per format].", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    limit: LimitOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """A local folder of Objaverse-XL files (glb, gltf, obj+mtl, stl, ply, off) sampled into coloured clouds."""
    licenses = [x.strip() for item in (license or []) for x in item.split(",") if x.strip()] or None
    term.run_ingest("objaverse", work, config, sets, root, workers, limit, strict, {
        "sources.objaverse.annotations": str(annotations) if annotations else None,
        "sources.objaverse.points": points,
        "sources.objaverse.licenses": licenses,
        "sources.objaverse.up_axis_override": up_axis,
    }, executor, ray_address, rebuild)


@fetch_cli.command("objaverse")
@guarded
def fetch_objaverse_cmd(
    root: Annotated[Optional[Path], typer.Option("--root", help="Objaverse root to fill [default: $MOV3D_OBJAVERSE_ROOT, else WORK/sources/objaverse].", show_default=False)] = None,
    work: WorkOpt = None,
    annotations: Annotated[Optional[Path], typer.Option("--annotations", help="Annotations table (.parquet/.csv/.json with fileIdentifier, source, license, fileType, sha256) [default: objaverse.xl.get_annotations(), cached in ~/.objaverse].", show_default=False)] = None,
    n: Annotated[Optional[int], typer.Option("--n", min=1, help="Select this many objects (a deterministic draw by --seed) [default: all that pass the filters].", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help=f"Seed of the draw; a larger --n keeps a smaller one's objects {term.base_help('fetch.objaverse.seed')}.", show_default=False)] = None,
    sources: Annotated[Optional[list[str]], typer.Option("--sources", help="Only these sources: github, thingiverse, smithsonian, sketchfab (comma-separated) [default: all].", show_default=False)] = None,
    licenses: Annotated[Optional[list[str]], typer.Option("--licenses", help="Only these licences, as the annotations spell them (comma-separated) [default: all].", show_default=False)] = None,
    file_types: Annotated[Optional[list[str]], typer.Option("--file-types", help="Only these file types [default: glb,obj,stl,ply,off: what ingest reads from one file].", show_default=False)] = None,
    ids: Annotated[Optional[Path], typer.Option("--ids", help="Reproduce a given selection: a text file of sha256 or fileIdentifier values (one per line), or another build's annotations.parquet.", show_default=False)] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="Try again the objects that failed in an earlier run.")] = False,
    processes: Annotated[Optional[int], typer.Option("--processes", "-j", min=1, help=f"Download processes (objaverse.xl's pool) {term.base_help('fetch.objaverse.processes')}.", show_default=False)] = None,
    batch_size: Annotated[Optional[int], typer.Option("--batch-size", min=1, help=f"Objects per objaverse.xl.download_objects call, whole GitHub repositories {term.base_help('fetch.objaverse.batch_size')}.", show_default=False)] = None,
    strict: StrictOpt = False,
) -> None:
    """Select Objaverse-XL objects from the annotations and download them (resumable) into ROOT/objects/,
    writing the selection as ROOT/annotations.parquet for `mov3d ingest objaverse`."""
    from mov3d.fetch import fetch_objaverse
    from mov3d.fetch.objaverse import summary_lines

    wd = WorkDir.at(work)
    with term.bar("fetch objaverse", "object") as bar:
        s = fetch_objaverse(wd, root=root, annotations=annotations, n=n, sources=term.csv_list(sources),
                            licenses=term.csv_list(licenses), ids=ids, retry_failed=retry_failed, progress=bar,
                            seed=seed, file_types=term.csv_list(file_types), processes=processes, batch_size=batch_size)
    term.show(summary_lines(s, wd, root_given=root is not None))
    if strict and s.failures:
        raise typer.Exit(1)


@ingest_cli.command("demo")
@guarded
def ingest_demo_cmd(
    work: WorkOpt = None,
    n: Annotated[Optional[int], typer.Option("--n", min=1, help=f"Objects and tabletops each; rooms = max(1, n//4) x 2 scans {term.base_help('demo.n')}.", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help=f"Random seed of the procedural data {term.base_help('demo.seed')}.", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    strict: StrictOpt = False,
    rebuild: RebuildOpt = False,
) -> None:
    """The embedded demo: procedural objects, tabletops and rooms in real formats, ingested (no downloads)."""
    from mov3d.build import procedural_stage
    from mov3d.progress import Stages

    wd = WorkDir.at(work)
    recipe = term.resolve(config, sets, {"demo.n": n, "demo.seed": seed}, wd, "ingest.demo", default="demo")
    with Stages() as stages:
        summaries = procedural_stage(wd, recipe, workers=workers, progress=stages, rebuild=rebuild)
    console.print(f"work directory: {wd.root}")
    term.report_ingest(summaries, strict)


# ------------------------------------------------------------------------------------------ render
@cli.command("render")
@guarded
def render_cmd(
    work: WorkOpt = None,
    views: Annotated[Optional[int], typer.Option("--views", min=1, help="Number of views; 5 = the paper's top, front, back, left, right.", show_default=False)] = None,
    view_set: Annotated[Optional[str], typer.Option("--view-set", help="Comma-separated view names, e.g. top,front,back,left,right,top_front_left (docs/cameras.md).", show_default=False)] = None,
    size: Annotated[Optional[int], typer.Option("--size", min=8, max=256, help=f"Image side in pixels {term.base_help('render.size')}.", show_default=False)] = None,
    radius: Annotated[Optional[int], typer.Option("--radius", min=0, help=f"Splat radius in pixels {term.base_help('render.radius')}.", show_default=False)] = None,
    val: Annotated[Optional[int], typer.Option("--val", min=0, help="Validation clouds, chosen by a hash of group_id [default: 1000, at most a tenth of the build].", show_default=False)] = None,
    shard_size: Annotated[Optional[int], typer.Option("--shard-size", min=1, help=f"Samples per shard {term.base_help('render.shard_size')}.", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """Render every cloud into orthographic RGB + depth views and write WebDataset shards. In a work
    directory that was rendered before, the options default to what it was rendered with (WORK/build.json):
    a rerun is a no-op, and other values are refused unless --rebuild."""
    from mov3d.build import render_stage
    from mov3d.render.stage import summary_lines

    wd = WorkDir.at(work)
    recipe = term.resolve(config, sets, {"render.size": size, "render.radius": radius, "render.val": val,
                                    "render.shard_size": shard_size}, wd, "render")
    with term.bar("render", "cloud") as bar:
        s = render_stage(wd, recipe, views, view_set, progress=bar, rebuild=rebuild,
                         executor=term.stage_executor(executor, workers, ray_address, recipe, "render"))
    term.show([f"shards in {wd.shards}"] + summary_lines(s))
    if strict and s.n_failures:
        raise typer.Exit(1)


# ------------------------------------------------------------------------------------------ train
@train_cli.command("pretrain")
@guarded
def train_pretrain(
    work: WorkOpt = None,
    config: Annotated[Optional[str], typer.Option("--config", "-c", help="Recipe name or .toml path [default: the work directory's pretraining recipe (pretrain_tiny in a `build demo` work dir), else pretrain_geolink].", show_default=False)] = None,
    shards: Annotated[Optional[str], typer.Option("--shards", help="Folder written by `mov3d render`, or a shard URL pattern (pipe:/brace) [default: WORK/shards].", show_default=False)] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run folder [default: WORK/runs/pretrain-<recipe>].", show_default=False)] = None,
    sets: SetOpt = None,
    resume: ResumeOpt = False,
    rebuild: RunRebuildOpt = False,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Stop early at this global step; the schedule keeps the recipe's length, so a rerun continues it exactly.", show_default=False)] = None,
) -> None:
    """Pretrain the GeoLink encoder (or an ablation) on WebDataset shards; writes checkpoints, TensorBoard logs,
    reconstructions and RUN/encoder.safetensors. Rerun the same command to continue (a finished run: nothing
    to do); other parameters on an existing run are refused unless --rebuild."""
    from mov3d.train.pretrain import run_pretrain
    from mov3d.train.runs import resolve_pretrain

    p = resolve_pretrain(WorkDir.at(work), config, shards, out, sets, resume=resume, rebuild=rebuild)
    with term.bar("pretrain", "step", batch=int(p.recipe["pretrain"]["batch_size"]), main_rank_only=True) as bar:
        term.show(run_pretrain(p.shards, p.run, p.recipe, resume=p.resume, progress=bar, max_steps=max_steps).lines())


@train_cli.command("finetune")
@guarded
def train_finetune(
    demos: Annotated[Optional[Path], typer.Option("--demos", help="Demonstrations folder (mov3d demos generate, or RLBench episodes) [default: WORK/demos].", show_default=False)] = None,
    encoder: Annotated[str, typer.Option("--encoder", help="RUN/encoder.safetensors, scratch (random-init GeoLink), or none (RVT alone).")] = "none",
    work: WorkOpt = None,
    config: Annotated[Optional[str], typer.Option("--config", "-c", help="Recipe [default: the work directory's finetuning recipe (finetune_tiny in a `build demo` work dir), else finetune_metaworld].", show_default=False)] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run folder [default: WORK/runs/finetune-<encoder>].", show_default=False)] = None,
    sets: SetOpt = None,
    resume: ResumeOpt = False,
    rebuild: RunRebuildOpt = False,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Stop after this many steps.", show_default=False)] = None,
) -> None:
    """Train the RVT-style multiview policy (fused with a GeoLink encoder, a random one, or none) on demos.
    Rerun the same command to continue (a finished run: nothing to do)."""
    from mov3d.train.finetune import run_finetune
    from mov3d.train.runs import resolve_finetune

    p = resolve_finetune(WorkDir.at(work), config, demos, encoder, out, sets, resume=resume, rebuild=rebuild,
                         max_steps=max_steps)
    if p.complete:
        return term.show(p.complete_lines())
    with term.bar("finetune", "step", batch=int(p.recipe["finetune"]["batch_size"])) as bar:
        term.show(run_finetune(p.demos, p.run, p.recipe, encoder, resume=p.resume, progress=bar, max_steps=max_steps).lines())


@train_cli.command("lerobot")
@guarded
def train_lerobot_cmd(
    dataset: Annotated[Path, typer.Option("--dataset", help="A LeRobotDataset (demos generate --as-lerobot; RGB only for ACT and Diffusion Policy: --no-lerobot-depth).")],
    out: Annotated[Path, typer.Option("--out", help="The run folder (lerobot-train's output_dir); an existing one with a checkpoint resumes.")],
    policy: Annotated[str, typer.Option("--policy", help="LeRobot's policy type: act, diffusion, ...")] = "act",
    steps: Annotated[int, typer.Option("--steps", min=1, help="Training steps.")] = 1000,
    seed: Annotated[int, typer.Option("--seed", help="The training seed.")] = 0,
    batch_size: Annotated[int, typer.Option("--batch-size", min=1, help="Samples per step (lerobot-train's default).")] = 8,
    save_freq: Annotated[int, typer.Option("--save-freq", min=1, help="A checkpoint every this many steps (a resume starts from the last).")] = 500,
    log_freq: Annotated[int, typer.Option("--log-freq", min=1, help="The training loss logged (and recorded in the learning curve) every this many steps.")] = 50,
    option: Annotated[Optional[list[str]], typer.Option("--option", help="A further lerobot-train argument, --key=value (repeatable; recorded).", show_default=False)] = None,
) -> None:
    """Train a LeRobot policy with LeRobot's own trainer (lerobot-train, in LeRobot's venv: make lerobot) on one
    thread, recording its CPU seconds, seed and learning curve in RUN/mov3d-train.json; rerun to continue."""
    from mov3d.train.lerobot import train_lerobot

    with term.bar(f"lerobot {policy}", "step", batch=batch_size) as bar:
        term.show(train_lerobot(dataset, out, policy, steps, seed, batch_size, save_freq, log_freq, option,
                                progress=bar).lines())


@demos_cli.command("generate")
@guarded
def demos_generate(
    out: Annotated[Optional[Path], typer.Option("--out", help="Demonstrations folder to write [default: WORK/demos, where `train finetune` looks].", show_default=False)] = None,
    work: WorkOpt = None,
    sim: SimOpt = "metaworld",
    tasks: Annotated[Optional[str], typer.Option("--tasks", help=f"Comma-separated tasks of the simulator [default: its own: {term.sims_help('tasks')}].", show_default=False)] = None,
    episodes: Annotated[Optional[int], typer.Option("--episodes", min=1, help=f"Successful episodes per task {term.base_help('demonstrations.episodes')}.", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help=f"Seed of the episode sequence {term.base_help('demonstrations.seed')}.", show_default=False)] = None,
    as_bags: Annotated[Optional[Path], typer.Option("--as-bags", help="Also write every episode as a ROS 2 MCAP bag, as a robot records it (30 Hz camera on realsense2_camera's topics, /tf_static, /tf, /joint_states), in AS_BAGS/<task>/episode<N>.", show_default=False)] = None,
    bag_camera: Annotated[Optional[str], typer.Option("--bag-camera", help=f"The simulator camera the bags record, any of its scene cameras [default: the simulator's first: {term.sims_help('cameras')}].", show_default=False)] = None,
    as_lerobot: Annotated[Optional[Path], typer.Option("--as-lerobot", help="Also write every control step of every episode into one LeRobotDataset v3.0 in AS_LEROBOT: per camera its RGB video and depth (is_depth_map), observation.state (end-effector pose, gripper opening, joints), the simulator's action, fps = the control rate; calibration in meta/info.json (docs/robot.md, 'LeRobot datasets').", show_default=False)] = None,
    lerobot_cameras: Annotated[Optional[str], typer.Option("--lerobot-cameras", help="--as-lerobot: these cameras only, comma-separated [default: every camera of the episodes].", show_default=False)] = None,
    lerobot_size: Annotated[Optional[int], typer.Option("--lerobot-size", min=8, help="--as-lerobot: images resized to SIZE x SIZE (area; depth nearest), intrinsics scaled [default: as rendered].", show_default=False)] = None,
    lerobot_depth: Annotated[bool, typer.Option("--lerobot-depth/--no-lerobot-depth", help="--as-lerobot: write each camera's depth (LeRobot's ACT and Diffusion Policy take RGB only).")] = True,
    keyframes: term.KeyframesOpt = None,
) -> None:
    """Run a simulator's scripted experts, keep successful episodes, store keyframes (RLBench-like layout)."""
    from mov3d.sim.generate import LeRobotExport, generate_demos

    out = out or WorkDir.at(work).root / "demos"
    export = LeRobotExport(tuple(term.split(lerobot_cameras)) if lerobot_cameras else None, lerobot_size, lerobot_depth)
    with term.bar("demos", "episode") as bar:
        term.show(generate_demos(term.split(tasks), episodes, out, seed=seed, as_bags=as_bags, bag_camera=bag_camera,
                                 keyframes=keyframes, sim=sim, as_lerobot=as_lerobot, lerobot_export=export,
                                 progress=bar).lines(out))


@demos_cli.command("scenes")
@guarded
def demos_scenes(
    out: Annotated[Path, typer.Option("--out", help="Folder of TO-Scene-style .npz scenes to write.")],
    sim: SimOpt = "metaworld",
    tasks: Annotated[str, typer.Option("--tasks", help="Comma-separated tasks of the simulator, or all (Meta-World: MT50).")] = "all",
    per_task: Annotated[int, typer.Option("--per-task", min=1, help="Scenes per task.")] = 8,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the scene states.")] = 0,
) -> None:
    """Randomised tabletop scenes of a simulator back-projected from RGB-D (a coloured pretraining corpus; ingest
    them with `mov3d ingest toscene --root OUT --variant vanilla`)."""
    from mov3d.sim.scenes import write_scenes

    with term.bar("scenes", "scene") as bar:
        s = write_scenes(out, None if tasks.strip() == "all" else term.split(tasks), per_task, seed, progress=bar, sim=sim)
    term.show(s.lines(out))
    if s.failures:
        raise typer.Exit(1)


@demos_cli.command("info")
@guarded
def demos_info(
    root: Annotated[Path, typer.Argument(help="A demonstrations folder (generated, RLBench's or imported), one task's folder, or one episode folder.")],
    as_json: Annotated[bool, typer.Option("--json", help='Print {"episodes": [{"task", "episode", "path", "keyframes": [{"position", "quaternion", "gripper_open"}]}]} instead of the summary.')] = False,
) -> None:
    """List tasks, episodes and keyframes of a demonstrations folder (reads RLBench pickles safely); an episode
    that does not read is one row naming its folder and the error, and the listing goes on."""
    from mov3d.demos.format import demos_summary, episodes_info

    if as_json:
        failures: list = []
        term.print_json(episodes_info(root, failures))
        raise typer.Exit(1 if failures else 0)
    s = demos_summary(root, require=True)
    term.show(s.lines())
    if s.failures:
        raise typer.Exit(1)


@demos_cli.command("show")
@guarded
def demos_show(
    episode: Annotated[Path, typer.Argument(help="One episode folder (.../episodes/episodeN).")],
    out: Annotated[Path, typer.Option("--out", help="The PNG to write.")],
    camera: Annotated[Optional[str], typer.Option("--camera", help="Which stored camera [default: the first].", show_default=False)] = None,
) -> None:
    """Draw the episode's first frame with its keyframe targets (numbered; green open, red closed) and the base
    frame's axes (x red, y green, z blue, 10 cm) projected through the stored calibration."""
    from mov3d.demos.show import show_episode

    term.show(show_episode(episode, out, camera).lines())


@demos_cli.command("import")
@guarded
def demos_import(
    recordings: Annotated[list[Path], typer.Argument(help="ROS 1 .bag files and ROS 2 bag folders (sqlite3 or MCAP); one recording = one episode.")],
    out: Annotated[Path, typer.Option("--out", help="The demonstrations folder to add the episodes to (what `train finetune --demos` reads).")],
    task: Annotated[str, typer.Option("--task", help="The task these recordings demonstrate (the episodes' task name).")],
    description: Annotated[str, typer.Option("--description", help="The task's description, stored with each episode.")] = "",
    color_topic: term.ColorTopicOpt = None,
    depth_topic: term.DepthTopicOpt = None,
    info_topic: term.InfoTopicOpt = None,
    base_frame: term.BaseFrameOpt = None,
    ee_frame: Annotated[Optional[str], typer.Option("--ee-frame", help="The end effector's tf frame, whose pose is each keyframe's target [default: tool0, ROS-Industrial's; a Franka: panda_hand].", show_default=False)] = None,
    calibration: term.CalibrationOpt = None,
    gripper_joint: Annotated[Optional[str], typer.Option("--gripper-joint", help="The sensor_msgs/JointState joint that opens the gripper [default: the one joint named *finger* or *gripper*].", show_default=False)] = None,
    gripper_topic: Annotated[Optional[str], typer.Option("--gripper-topic", help="A std_msgs Bool or Float topic with the gripper's state, instead of a joint.", show_default=False)] = None,
    gripper_threshold: Annotated[Optional[float], typer.Option("--gripper-threshold", help="Open above this joint value, with a hysteresis band of a fifth of its range around it [default: the midpoint of its range in the recording; a gripper that does not move is open].", show_default=False)] = None,
    gripper_closes_increasing: Annotated[bool, typer.Option("--gripper-closes-increasing", help="The joint grows as the gripper closes (Robotiq 2F-85), not as it opens (Franka).")] = False,
    joint_states_topic: Annotated[Optional[str], typer.Option("--joint-states-topic", help="The sensor_msgs/JointState topic of --gripper-joint [default: /joint_states].", show_default=False)] = None,
    max_skew: term.MaxSkewOpt = None,
    depth_scale: term.DepthScaleOpt = None,
    keyframes: term.KeyframesOpt = None,
    camera: Annotated[Optional[str], typer.Option("--camera", help="LeRobotDataset: the camera to import (observation.images.NAME, with its NAME_depth) [default: the first camera with depth].", show_default=False)] = None,
    state: Annotated[Optional[str], typer.Option("--state", help="LeRobotDataset: the vector feature holding the end effector's pose [default: observation.state].", show_default=False)] = None,
    pose: Annotated[Optional[str], typer.Option("--pose", help="LeRobotDataset: how the state holds the pose: mov3d (elements ee_x .. ee_qw), pos-quat (x y z qx qy qz qw), pos-quat-wxyz, pos-axisangle (LIBERO), pos-euler, matrix (4x4 row-major) [default: mov3d when the state names them].", show_default=False)] = None,
    pose_at: Annotated[Optional[int], typer.Option("--pose-at", min=0, help="LeRobotDataset: the state element the pose starts at [default: 0].", show_default=False)] = None,
    euler: Annotated[Optional[str], typer.Option("--euler", help="LeRobotDataset, --pose pos-euler: the axis order, scipy's (lower case extrinsic, upper case intrinsic) [default: xyz].", show_default=False)] = None,
    gripper: Annotated[Optional[str], typer.Option("--gripper", help="LeRobotDataset: the gripper's reading, a state element's name or FEATURE:INDEX (e.g. action:6) [default: the state's gripper_opening].", show_default=False)] = None,
    intrinsics: Annotated[Optional[str], typer.Option("--intrinsics", help="LeRobotDataset without calibration: the colour camera's 'fx fy cx cy' (pixel centres at integers, as camera_info) or a camera_info YAML.", show_default=False)] = None,
) -> None:
    """Import a robot's RGB-D recordings (realsense2_camera's topics, tf, the gripper) as demonstration episodes in
    the base frame, keyframes by the project's rule; a recording that does not read is a failure row. A LeRobotDataset
    (a folder with meta/info.json) is read as one episode per LeRobot episode (docs/robot.md, 'LeRobot datasets')."""
    from mov3d.demos.sources import import_demonstrations

    given = dict(color_topic=color_topic, depth_topic=depth_topic, info_topic=info_topic, base_frame=base_frame,
                 calibration=calibration, depth_scale=depth_scale, max_skew=max_skew, ee_frame=ee_frame,
                 gripper_joint=gripper_joint, gripper_topic=gripper_topic, gripper_threshold=gripper_threshold,
                 gripper_closes_increasing=gripper_closes_increasing or None, joint_states_topic=joint_states_topic,
                 keyframes=keyframes, camera=camera, state=state, pose=pose, pose_at=pose_at, euler=euler,
                 gripper=gripper, intrinsics=intrinsics)
    with term.bar("import", "item") as bar:
        term.show(import_demonstrations(recordings, out, task, description, given, progress=bar).lines())


@cli.command("predict")
@guarded
def predict_cmd(
    recording: Annotated[Path, typer.Argument(help="A ROS 1 .bag file or ROS 2 bag folder.")],
    policy: Annotated[Path, typer.Option("--policy", help="A finetune run folder (or its policy.safetensors).")],
    at: Annotated[float, typer.Option("--at", help="Seconds after the recording's first colour frame.")] = 0.0,
    task: Annotated[Optional[str], typer.Option("--task", help="The task to act on [default: the policy's only task].", show_default=False)] = None,
    color_topic: term.ColorTopicOpt = None,
    depth_topic: term.DepthTopicOpt = None,
    info_topic: term.InfoTopicOpt = None,
    base_frame: term.BaseFrameOpt = None,
    calibration: term.CalibrationOpt = None,
    max_skew: term.MaxSkewOpt = None,
    depth_scale: term.DepthScaleOpt = None,
) -> None:
    """Print, as JSON, the action mov3d.policy.load(RUN).act gives for one frame of a recording: the next
    keyframe's position (m) and quaternion (x y z w) in the base frame and the gripper's state."""
    from mov3d.policy.predict import predict_recording

    opts = term.import_options(color_topic=color_topic, depth_topic=depth_topic, info_topic=info_topic,
                               base_frame=base_frame, calibration=calibration, depth_scale=depth_scale, max_skew=max_skew)
    term.print_json(predict_recording(policy, recording, at, task, opts))


@cli.command("serve")
@guarded
def serve_cmd(
    policy: Annotated[Path, typer.Option("--policy", help="A finetune run folder (or its policy.safetensors).")],
    host: Annotated[str, typer.Option("--host", help="Address to listen on. Any but loopback (127.0.0.1, ::1, localhost) needs a token.")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", min=0, max=65535, help="TCP port (0: a free one, printed).")] = 8000,
    device: Annotated[str, typer.Option("--device", help="Where the network runs: cpu or cuda (cuda:N).")] = "cpu",
    token: Annotated[Optional[str], typer.Option("--token", envvar="MOV3D_SERVE_TOKEN", help="A shared secret every client must send (PolicyClient(url, token=...)); set MOV3D_SERVE_TOKEN rather than --token, which other users see in ps.", show_default=False)] = None,
) -> None:
    """Answer act requests for mov3d.client.PolicyClient over a websocket: the policy loaded once, msgpack messages
    with numpy arrays as typed bytes (never pickle), at most 16 MiB each; one log line per request; SIGINT or
    SIGTERM closes the connections and stops it (docs/deploy.md)."""
    from mov3d.policy.serve import run_server

    term.show_info_logs()
    summary = run_server(policy, host, port, device, token, ready=lambda server: term.show(server.ready_lines()))
    term.show(summary.lines())


@cli.command("eval")
@guarded
def eval_cmd(
    policy: Annotated[Optional[str], typer.Option("--policy", help="A finetune run folder, expert, keyframe-expert[:RULE] (the expert's keyframes, by the keyframe rule pause (default) or via, replayed once through the policy's controller: is the task feasible for it), keyframe-expert:heatmap=N (the same with every target decoded through N-pixel heatmaps: the ceiling a policy's heatmap resolution sets), noop, open-loop:DEMOS (each task's average demo, executed blind), or lerobot:RUN (a policy lerobot-train saved, ACT or Diffusion Policy, acting every control step through LeRobot's venv; lerobot:RUN:FIELD=VALUE+... sets fields of its config before it loads, e.g. num_inference_steps=10); comma-separated [default: the newest finetune run in WORK/runs].", show_default=False)] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Folder for results.csv / results.md (and videos) [default: WORK/eval].", show_default=False)] = None,
    work: WorkOpt = None,
    sim: term.SimOrPolicyOpt = None,
    tasks: Annotated[Optional[str], typer.Option("--tasks", help=f"Comma-separated tasks of the simulator [default: the tasks the first policy was trained on, else the simulator's own: {term.sims_help('tasks', 'eval')}].", show_default=False)] = None,
    episodes: Annotated[Optional[int], typer.Option("--episodes", min=1, help=f"Seeded episodes per task {term.base_help('eval.episodes')}.", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help=f"Seed of the evaluation episodes (same seed, same episodes) {term.base_help('eval.seed')}.", show_default=False)] = None,
    blank: Annotated[bool, typer.Option("--blank", help="Feed the policy blank images (control: must fall to no-op).")] = False,
    baselines: Annotated[Optional[bool], typer.Option("--baselines/--no-baselines", help="Also evaluate the expert and no-op [default: baselines].", show_default=False)] = None,
    video: Annotated[int, typer.Option("--video", min=0, help="Write videos of the policy views for this many episodes per task.")] = 0,
    perturb: Annotated[str, typer.Option("--perturb", help="COLOSSEUM factors, comma-separated, evaluated one at a time: none, mo_color, mo_texture, mo_size, ro_color, ro_texture, table_color, table_texture, light_color, distractor, background_texture, camera_pose, all (every factor at once).")] = "none",
    textures: Annotated[Optional[Path], typer.Option("--textures", help="A folder of images for the texture factors [default: procedural textures].", show_default=False)] = None,
    first_episode: Annotated[int, typer.Option("--first-episode", help="Index of the first episode (episode e resets with seed 1,000,000 + e; a policy's demonstration layouts are refused).")] = 0,
    camera: Annotated[Optional[str], typer.Option("--camera", help=f"Act through mov3d.policy.load(RUN).act, the deployment path, on this one camera of the simulator, any of its scene cameras ({term.sims_help('cameras')}, ...) [default: the policy's own path over the simulator's default cameras].", show_default=False)] = None,
    fixed_rotation: Annotated[bool, typer.Option("--fixed-rotation", help="Replace every keyframe's orientation (the expert replay's or the policy's) by the episode's start orientation: the control that says the orientation matters (recorded as fixed_rotation in results.json).")] = False,
    server: Annotated[Optional[str], typer.Option("--server", help="With --camera: act through the `mov3d serve` at this URL (ws://HOST:PORT; token: $MOV3D_SERVE_TOKEN), which must serve the weights of --policy.", show_default=False)] = None,
) -> None:
    """Success rates with 95% Wilson intervals, per task and on average, beside the expert's and no-op's."""
    from mov3d.analysis.evaluation import run_evaluation

    with term.bar("eval", "episode") as bar:
        term.show(run_evaluation(term.split(policy), out, work, term.split(tasks), episodes, seed, blank=blank,
                             baselines=baselines, video=video, settings=perturb, textures=textures,
                             first_episode=first_episode, camera=camera, sim=sim, fixed_rotation=fixed_rotation, server=server,
                             progress=bar).lines())


@cli.command("eval-table")
@guarded
def eval_table_cmd(
    results: Annotated[list[Path], typer.Argument(help="`mov3d eval` output folders (or their results.csv / results.json): each policy's clean evaluation and its `--perturb` evaluations; the per-episode outcomes are read from results.json.")],
    out: Annotated[Optional[Path], typer.Option("--out", help="Also write the table to this markdown file.", show_default=False)] = None,
    pixels: Annotated[bool, typer.Option("--pixels", help="Also render the clean and perturbed scenes of the first 3 episodes per task as the policies see them and report the share of pixels each setting changes.")] = False,
    relative: Annotated[bool, typer.Option("--relative", help="First the table in the paper's form: successes k/n per condition and task, and the relative drop from clean on the same episodes.")] = False,
    grasp_stage: Annotated[Optional[str], typer.Option("--grasp-stage", help="Comma-separated tasks whose grasp stage (the object held and lifted) gets the same table: the stages of an insertion task.", show_default=False)] = None,
) -> None:
    """Success per condition and perturbation (as COLOSSEUM's figure 1b), training seeds (policies named <condition>-s<seed>) pooled,
    each drop paired with the clean outcomes of the same episodes (t-interval over training seeds, p); a setting that changes
    no outcome is marked; then each condition's drop against the first condition's (t-interval, p, minimal detectable difference)."""
    from mov3d.analysis.perturbation_tables import eval_table

    table = eval_table(results, out, pixels=pixels, relative=relative, grasp_tasks=term.split(grasp_stage) or ())
    term.show([table] + ([f"table: {out}"] if out is not None else []))


@cli.command("results")
@guarded
def results_cmd(
    evals: Annotated[list[Path], typer.Argument(help="mov3d eval output folders (each holds results.json).")],
    out: Annotated[Path, typer.Option("--out", help="Folder for results.md, results.csv, paired.csv and, where a policy's control twin is given (its --fixed-rotation or --blank evaluation), twins.csv.")],
    reproduces: Annotated[Optional[Path], typer.Option("--reproduces", help="Also write OUT/reproduce.md: does each evaluation give, episode by episode, the outcomes of the same-named folder under this one?", show_default=False)] = None,
) -> None:
    """The experiment's tables from several eval outputs: per-task success with Wilson intervals, per-seed
    averages, paired differences over training seeds (t-interval, p, minimal detectable difference), each policy
    against its control twin episode by episode (exact McNemar)."""
    from mov3d.analysis.eval_tables import write_results

    md, conds = write_results(evals, out, reproduces)
    written = [md] + [out / n for n in ("results.csv", "paired.csv", "twins.csv") if (out / n).exists()]
    term.show([md.read_text(), f"{len(conds)} conditions; tables: " + ", ".join(map(str, written))])


@cli.command("results-figure")
@guarded
def results_figure_cmd(
    experiments: Annotated[list[str], typer.Argument(metavar="NAME=RESULTS", help="`mov3d results` output folders (their paired.csv), each named as the figure should label it; repeatable, drawn in order.")],
    out: Annotated[Path, typer.Option("--out", help="The PNG to write.")],
) -> None:
    """The paired differences of several experiments in one figure: per comparison the mean difference of the
    task-averaged success over training seeds with its 95% t-interval, over a band of +-MDD."""
    from mov3d.analysis.differences_figure import parse_experiments, write_differences_figure

    path, rows = write_differences_figure(parse_experiments(experiments), out)
    term.show([f"{d.experiment}: {d.a} - {d.b} {d.mean:+.1f} [{d.low:+.1f}, {d.high:+.1f}] points, MDD {d.mdd:.1f} "
               f"({d.n} seeds)" for d in rows] + [f"figure: {path}"])


# ------------------------------------------------------------------------------------------ stats
@cli.command("probe")
@guarded
def probe_cmd(
    encoder: Annotated[list[str], typer.Option("--encoder", metavar="NAME=SPEC", help="NAME=SPEC, repeatable: SPEC is RUN/encoder.safetensors (or a snapshot RUN/encoders/step-N.safetensors), a finetune run folder (the encoder inside the policy), or scratch:RUN/encoder.safetensors (random init of that architecture); names X@STEP also draw R² against STEP.", show_default=False)],
    out: Annotated[Path, typer.Option("--out", help="Folder for probe.csv, probe.md and probe.png.", show_default=False)],
    tasks: Annotated[Optional[str], typer.Option("--tasks", help="Comma-separated tasks of the simulator [default: the recipe's probe.tasks, the policy experiment's four Meta-World tasks].", show_default=False)] = None,
    episodes: Annotated[Optional[int], typer.Option("--episodes", min=2, help="Seeded episodes per task, test episodes included [default: probe.episodes].", show_default=False)] = None,
    frames_per_episode: Annotated[Optional[int], typer.Option("--frames-per-episode", min=1, help="Expert states per episode, evenly spaced along its trajectory [default: probe.frames_per_episode].", show_default=False)] = None,
    test_episodes: Annotated[Optional[int], typer.Option("--test-episodes", min=1, help="Episodes per task held out (all their frames) to score R² [default: probe.test_episodes].", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Seed of the layouts, the train/test split and the CV folds [default: probe.seed].", show_default=False)] = None,
    sim: SimOpt = "metaworld",
) -> None:
    """A linear probe of what encoders learned, for a policy: frozen features of a simulator's scenes rendered as the
    policy sees them -> ridge regression (penalty by cross-validation over training episodes) -> R² on held-out
    episodes for the object, goal and gripper positions, every encoder on the same frames."""
    from mov3d.analysis.probe import parse_encoder_specs, run_probe

    with term.bar("probe", "frame") as bar:
        term.show(run_probe(parse_encoder_specs(encoder), out, tasks=term.split(tasks), episodes=episodes,
                        frames_per_episode=frames_per_episode, test_episodes=test_episodes, seed=seed,
                        progress=bar, sim=sim).lines())


@cli.command("stats")
@guarded
def stats_cmd(
    work: WorkOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Folder for pictures and report.html [default: WORK/stats].", show_default=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON instead of tables.")] = False,
    config: Annotated[Optional[str], typer.Option("--config", "-c", help="Recipe whose [targets] the build is compared with [default: the recipe the work directory was built with, else 3dmov].", show_default=False)] = None,
) -> None:
    """What is in a build (manifests and shards only, no re-rendering): clouds per source and variant, points per
    cloud, bbox extents, licences, splits, shards, failures; histograms, a contact sheet, thumbnails and report.html."""
    from mov3d.stats.report import build_stats

    wd = WorkDir.at(work)
    r = build_stats(wd, out, term.resolve(config, None, work=wd)["targets"])  # the recipe the work dir was built with
    if as_json:
        console.print_json(r.json)
        return
    term.show(r.printable + [f"report: {r.paths['report']}"])


@cli.command("failures")
@guarded
def failures_cmd(
    work: WorkOpt = None,
    stage: Annotated[Optional[str], typer.Option("--stage", help="Only this stage (ingest, render).", show_default=False)] = None,
) -> None:
    """Every failed input, one tab-separated line each: stage, source, path, error type, reason
    (from manifests/failures.parquet)."""
    from mov3d.stats.quality import failure_lines

    for line in failure_lines(WorkDir.at(work), stage):
        typer.echo(line)  # tabs stay tabs


@cli.command("verify")
@guarded
def verify_cmd(work: WorkOpt = None) -> None:
    """Re-read every shard: sha256 against shards.parquet, every member decodes, counts match the manifests,
    no sample in two splits. Exits 1 with the list of problems."""
    from mov3d.stats.verify import verify_lines

    with term.bar("verify", "shard") as bar:
        problems, lines = verify_lines(WorkDir.at(work), progress=bar)
    term.show(lines)
    if problems:
        raise typer.Exit(1)


@cli.command("licenses")
@guarded
def licenses_cmd(
    work: WorkOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="CSV listing [default: WORK/licenses.csv]; a .md summary is written beside it.", show_default=False)] = None,
) -> None:
    """Licence counts and, per sample, its source, identifier and licence (to publish a build lawfully)."""
    from mov3d.stats.licenses import licenses_lines

    term.show(licenses_lines(WorkDir.at(work), out))


@cli.command("build")
@guarded
def build_cmd(
    recipe: Annotated[str, typer.Argument(help="Recipe name (demo, 3dmov, 3dmov_no_scannet, ...) or .toml path.")],
    work: WorkOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """Run ingest -> render (-> pretrain) as the recipe's [build] table says, resumable stage by stage. The
    work directory remembers the recipe and each stage's parameters (WORK/build.json): later commands there
    default to them, and a stage rerun with other parameters is refused unless --rebuild."""
    from mov3d.build import report_lines, run_build
    from mov3d.progress import Stages

    r = term.resolve(recipe, sets)
    wd = WorkDir.at(work)
    with Stages(announce=lambda s: console.print(f"[build] {s}")) as stages:
        rep = run_build(r, wd, progress=stages, rebuild=rebuild,
                        executor=term.stage_executor(executor, workers, ray_address, r, "ingest"))
    term.show(report_lines(rep) + [f"work directory: {wd.root}"])


app = cli
