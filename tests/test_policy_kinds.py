"""The policy-kind interface (mov3d.policy.kinds) proved by a kind that is not RVT: a tiny policy that regresses the
next keyframe from the mean of its cloud trains two steps with mov3d's trainer, saves and loads by the kind its
policy.json names, evaluates in Meta-World and answers through `mov3d serve` exactly as in-process — with no
change to the trainer, the evaluation or the server."""

from dataclasses import dataclass, field

import numpy as np
import pytest
import torch
from torch import nn

from mov3d.client import Action
from mov3d.config import DictConfig, recipe_field
from mov3d.policy.kinds import KINDS, PolicyKind, get_kind, register


@dataclass
class TinyConfig(DictConfig):
    bounds: tuple = recipe_field("policy.bounds", tuple)
    views: tuple = recipe_field("policy.views", tuple)
    img_size: int = recipe_field("policy.img_size")
    tasks: tuple = ()
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_recipe(cls, recipe: dict, tasks=()):
        return cls(**cls.recipe_values(recipe), tasks=tuple(tasks))

    @property
    def predicts_rotation(self) -> bool:
        return False


@dataclass
class TinyBatch:
    x: torch.Tensor  # [B, 6]: mean point and colour of the cloud
    task: torch.Tensor
    target: torch.Tensor
    gripper_open: torch.Tensor


class TinyPolicy(nn.Module):
    kind = "tiny"

    def __init__(self, cfg: TinyConfig, encoder=None):
        super().__init__()
        self.cfg, self.encoder = cfg, None
        self.head = nn.Linear(6 + max(1, len(cfg.tasks)), 5)

    def features(self, xyz, rgb, task):
        x = np.r_[np.asarray(xyz, np.float32).mean(0) if len(xyz) else np.zeros(3, np.float32),
                  np.asarray(rgb, np.float32).mean(0) / 255 if len(rgb) else np.zeros(3, np.float32)]
        return torch.as_tensor(x, dtype=torch.float32)

    def _out(self, x, task):
        onehot = torch.nn.functional.one_hot(task, self.head.in_features - 6).float()
        return self.head(torch.cat([x, onehot], dim=-1))

    def make_batch(self, samples, idx, rng, aug, blank=False):
        s = [samples[i] for i in idx]
        return TinyBatch(torch.stack([self.features(x.xyz, x.rgb, x.task) for x in s]), torch.tensor([x.task for x in s]),
                         torch.tensor(np.stack([x.target for x in s]), dtype=torch.float32),
                         torch.tensor([x.gripper_open for x in s]) > 0.5)

    def forward(self, batch):
        o = self._out(batch.x, batch.task)
        return {"position": torch.nn.functional.mse_loss(o[:, :3], batch.target),
                "gripper": torch.nn.functional.cross_entropy(o[:, 3:], batch.gripper_open.long())}

    def _action(self, o):
        lo, hi = np.asarray(self.cfg.bounds, np.float64).reshape(2, 3)
        return Action(np.clip(o[:3].numpy().astype(np.float64), lo, hi), np.array([0.0, 0.0, 0.0, 1.0]),
                      bool(o[3:].argmax() == 1))

    @torch.no_grad()
    def decide(self, batch):
        return [self._action(o) for o in self._out(batch.x, batch.task)]

    @torch.no_grad()
    def act_on_cloud(self, xyz, rgb, task_index, settings=None, blank=False, views_out=None):
        x = self.features(xyz, rgb, task_index)
        return self._action(self._out(x[None], torch.tensor([task_index]))[0])

    def info(self):
        return {"rot_bins": 0}


@pytest.fixture
def tiny_kind():
    register(PolicyKind("tiny", TinyConfig, TinyPolicy))
    yield
    KINDS.pop("tiny", None)


def test_a_second_kind_trains_evaluates_and_serves_through_the_interface(tmp_path, tiny_kind):
    from mov3d.analysis.evaluation import run_evaluation
    from mov3d.config import load_recipe
    from mov3d.policy import load
    from mov3d.policy.io import load_policy
    from mov3d.policy.serve import PolicyServer, policy_metadata
    from mov3d.sim.generate import generate_demos
    from mov3d.train.finetune import run_finetune

    generate_demos(["reach-v3"], 2, tmp_path / "demos", seed=0, size=64)
    rec = load_recipe("finetune_tiny", ["finetune.steps=2", "finetune.batch_size=2", "finetune.warmup_steps=1"])
    s = run_finetune(tmp_path / "demos", tmp_path / "run", rec, "none", kind="tiny")
    assert s.steps == 2 and all(np.isfinite(v) for _, v in s.losses) and "translation_error_m" in s.offline
    import json

    assert json.loads((tmp_path / "run" / "policy.json").read_text())["policy_kind"] == "tiny"
    model = load_policy(tmp_path / "run")
    assert isinstance(model, TinyPolicy) and get_kind("tiny").model is TinyPolicy
    ev = run_evaluation([str(tmp_path / "run")], tmp_path / "eval", tasks=["reach-v3"], episodes=1, seed=0,
                        baselines=False, first_episode=500)
    assert json.loads(ev.results_json.read_text())["policies"][0]["tasks"]["reach-v3"]["episodes"] == 1
    policy = load(tmp_path / "run")
    from test_deploy import CAM, K, scene_frame

    rgb, depth, _ = scene_frame(K, CAM)
    srv = PolicyServer(policy, policy_metadata(tmp_path / "run", policy), port=0).start()
    try:
        from mov3d.client import PolicyClient

        with PolicyClient(srv.url) as client:
            assert client.metadata["rot_bins"] == 0 and client.tasks == ("reach-v3",)
            assert client.act(rgb, depth, K, CAM) == policy.act(rgb, depth, K, CAM)
    finally:
        srv.stop()


def test_an_unknown_kind_is_one_line():
    from mov3d.errors import Mov3dError

    with pytest.raises(Mov3dError, match="unknown policy kind 'nosuch'.*rvt"):
        get_kind("nosuch")
