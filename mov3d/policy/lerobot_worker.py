"""The LeRobot side of mov3d's ``lerobot`` policy kind: a LeRobot policy, loaded by lerobot itself, acting on the
observations mov3d sends over stdin, its actions back on stdout. Runs in LeRobot's own interpreter
(``.venv-lerobot``: Python >= 3.12, lerobot's torch), as ``python lerobot_worker.py``, never in mov3d's: this file
imports the standard library, numpy, torch and lerobot only (not mov3d).

Messages both ways (``mov3d.policy.lerobot`` writes and reads them; no pickle anywhere):

    4 bytes     big-endian length n of the header
    n bytes     the header, JSON: {"op": ..., "arrays": [[name, nbytes], ...], ...}
    then, per array in the header's order, its bytes in NumPy's .npy format (read with allow_pickle=False)

Requests: ``{"op": "load", "path": PRETRAINED_MODEL_DIR, "threads": 1, "overrides": {field: value}}`` -> ``{"ok": true, "type", "n_action_steps",
"input_features", "output_features"}``; ``{"op": "reset"}`` (a new episode: the action queue emptied);
``{"op": "act", "task": str}`` with one array per input feature (images [H, W, 3] uint8, the state [D] float32)
-> ``{"ok": true}`` with the array ``action`` [A] float32 (the policy's ``select_action`` through the checkpoint's own
pre- and post-processors: normalisation in, unnormalisation out); ``{"op": "cpu"}`` -> ``{"ok": true, "cpu_s"}`` (the worker's CPU seconds so far); ``{"op": "close"}``. A failed request answers
``{"ok": false, "error": "..."}`` and the worker goes on.
"""

import io
import json
import os
import struct
import sys

if __name__ == "__main__":  # run as a script: its folder (mov3d/policy, which holds mov3d's lerobot.py) off the path
    sys.path = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]


def read_message(stream):
    import numpy as np

    head = stream.read(4)
    if len(head) < 4:
        return None, {}
    (n,) = struct.unpack(">I", head)
    header = json.loads(stream.read(n))
    arrays = {}
    for name, size in header.get("arrays", []):
        arrays[name] = np.load(io.BytesIO(stream.read(size)), allow_pickle=False)
    return header, arrays


def write_message(stream, header: dict, arrays: dict | None = None) -> None:
    import numpy as np

    blobs = []
    for name, a in (arrays or {}).items():
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
        blobs.append((name, buf.getvalue()))
    header = {**header, "arrays": [[name, len(b)] for name, b in blobs]}
    data = json.dumps(header).encode()
    stream.write(struct.pack(">I", len(data)) + data + b"".join(b for _, b in blobs))
    stream.flush()


class Worker:
    def __init__(self):
        self.policy = self.pre = self.post = None

    def load(self, path: str, threads: int = 1, overrides: dict | None = None) -> dict:
        import torch

        torch.set_num_threads(int(threads))
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        cfg = PreTrainedConfig.from_pretrained(path)
        cfg.device = "cpu"
        for k, v in (overrides or {}).items():  # how it samples (num_inference_steps, ...): fields of its config only
            if k not in type(cfg).__dataclass_fields__:
                raise ValueError(f"{cfg.type} has no config field {k!r}")
            setattr(cfg, k, v)
        self.policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
        self.policy.eval()
        self.pre, self.post = make_pre_post_processors(self.policy.config, pretrained_path=path,
                                                       preprocessor_overrides={"device_processor": {"device": "cpu"}})
        feats = lambda fs: {k: {"type": str(getattr(v.type, "value", v.type)), "shape": list(v.shape)}  # noqa: E731
                            for k, v in fs.items()}
        return {"type": cfg.type, "n_action_steps": int(getattr(cfg, "n_action_steps", 1)),
                "input_features": feats(cfg.input_features), "output_features": feats(cfg.output_features)}

    def reset(self) -> dict:
        self.policy.reset()
        return {}

    def act(self, task: str, arrays: dict) -> tuple[dict, dict]:
        import torch

        obs = {}
        for k, a in arrays.items():
            t = torch.from_numpy(a)
            if t.dtype == torch.uint8:  # an image [H, W, 3] -> [1, 3, H, W] float in [0, 1], as LeRobot's envs give
                t = t.permute(2, 0, 1).float().div_(255.0)
            obs[k] = t.float().unsqueeze(0)
        obs["task"] = [task]
        with torch.inference_mode():
            action = self.post(self.policy.select_action(self.pre(obs)))
        return {}, {"action": action.squeeze(0).float().cpu().numpy()}


def main() -> int:
    src, dst = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # whatever lerobot prints goes to stderr, never into the messages
    w = Worker()
    while True:
        header, arrays = read_message(src)
        if header is None or header.get("op") == "close":
            return 0
        try:
            op = header["op"]
            if op == "load":
                reply, out = w.load(header["path"], header.get("threads", 1), header.get("overrides")), {}
            elif op == "reset":
                reply, out = w.reset(), {}
            elif op == "act":
                reply, out = w.act(header.get("task", ""), arrays)
            elif op == "cpu":  # the worker's own CPU seconds so far (benchmarks/peer_act_cost.py)
                import time

                reply, out = {"cpu_s": time.process_time()}, {}
            else:
                raise ValueError(f"unknown op {op!r}")
            write_message(dst, {"ok": True, **reply}, out)
        except Exception as e:  # noqa: BLE001 - one line back to mov3d, the worker goes on
            write_message(dst, {"ok": False, "error": f"{type(e).__name__}: {e}"})


if __name__ == "__main__":
    sys.exit(main())
