"""The command blocks of README.md and docs/*.md as a reader meets them, and what the docs test runs of them
(tests/test_docs_run.py): the substitutions that make a page's commands run at test sizes on data the test makes,
written once, here.

A fenced block is

- ``json``: parsed;
- ``python``: executed, in a folder holding the page's files (``runs/bear``: a tiny trained policy; the camera
  arrays ``rgb``, ``depth``, ``K``, ``T_base_optical`` a driver would give), after ``SUBSTITUTIONS``;
- a shell block (no language, ``bash``, ``sh``) whose lines start with a command (``COMMANDS``): each command
  (backslash continuations joined, comments dropped) run by bash after ``SUBSTITUTIONS``, ``make TARGET`` as
  ``make -n TARGET`` (the target exists and resolves; experiments take hours); a line ``$ CMD`` followed by output
  lines is run and the output's stable part (each line's words before its first number or path) compared;
- anything else (a diagram, a file layout): not a command block.

A block a test cannot run here (a ROS 2 node, a GPU, the network, a cluster, a user's own data, another
environment) carries ``<!-- docs-test: not run: REASON -->`` on the line before it; the test counts those.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
NOT_RUN = re.compile(r"<!--\s*docs-test:\s*not run:\s*(.+?)\s*-->")
FENCE = re.compile(r"^```([a-z]*)\n(.*?)^```", re.S | re.M)
COMMANDS = ("mov3d", "make", "python", "pip", "export", "torchrun", "ray", "tensorboard", "lerobot-edit-dataset",
            "lerobot-train", "OMP_NUM_THREADS=1", "HF_HUB_OFFLINE=1", "$")

#: what makes a page's commands run here: (regex, replacement); {names} are the test's fixtures (test_docs_run.py)
TINY_FINETUNE = ("--set finetune.steps=2 --set finetune.batch_size=2 --set finetune.warmup_steps=1 "
                 "--set finetune.val_episodes=1 --set policy.dim=32 --set policy.heads=2 --set policy.img_size=64 "
                 "--set policy.heatmap_size=16")
SUBSTITUTIONS = [
    (r"--episodes \d+", "--episodes 1"),
    (r'WORK/shards/train-\{000000\.\.000009\}\.tar', "{demo_shards}"),
    (r"-j 32\b", "-j 2"),
    (r"export MOV3D_WORK=/data/3dmov", "export MOV3D_WORK={work}"),
    (r"mov3d ingest objaverse -j", "mov3d ingest objaverse --root {sources}/objaverse -j"),
    (r"/data/scannet/scans", "{sources}/scannet/scans"),
    (r"/data/TO-Scene", "{sources}/toscene"),
    (r"recordings/\*\.bag", "{bags}/reach-v3/episode*"),
    (r"recordings/trial3\.bag", "{bags}/reach-v3/episode1"),
    (r"--at 2\.0", "--at 0.5"),
    (r"RUN/encoder\.safetensors|runs/geolink/encoder\.safetensors", "{encoder}"),
    (r"'policy\.bounds=\[[^\]]*\]'", "'policy.bounds=[-0.55,0.25,-0.05,0.55,1.05,0.55]'"),  # the bags' workspace
    (r"--demos RECORDINGS", "--demos demos"),
    (r"--out RUN2", "--out runs/real"),
    (r"(mov3d train finetune .*)", r"\1 " + TINY_FINETUNE),
    (r"^(OMP_NUM_THREADS=1 )?make( -j2)? ", "make -n -C {repo} "),
    (r"experiments/", "{repo}/experiments/"),
    (r"--out docs/images/", "--out "),
    (r"ws://127\.0\.0\.1:8000", "{server_url}"),
]


@dataclass
class Block:
    page: Path
    line: int  # of the opening fence
    lang: str
    text: str
    not_run: str | None  # the marker's reason

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    @property
    def kind(self) -> str:
        """json | python | shell | other (a diagram, a layout)."""
        if self.lang in ("json", "python"):
            return self.lang
        if self.lang in ("", "bash", "sh") and any(ln.split()[0] in COMMANDS for ln in self.lines()):
            return "shell"
        return "other"

    def lines(self) -> list[str]:
        """The block's lines with continuations joined and comments dropped (a ``#`` after a space)."""
        out, cur = [], ""
        for raw in self.text.splitlines():
            ln = raw.rstrip()
            if not ln.strip() or ln.lstrip().startswith("#"):
                continue
            cur += ln[:-1] + " " if ln.endswith("\\") else ln
            if not ln.endswith("\\"):
                out.append(re.sub(r"\s+#\s.*$", "", cur).strip())
                cur = ""
        return [ln for ln in out if ln]

    def commands(self) -> list[str]:
        return [ln for ln in self.lines() if ln.split()[0] in COMMANDS]


def blocks() -> list[Block]:
    out = []
    for page in PAGES:
        text = page.read_text()
        for m in FENCE.finditer(text):
            before = text[:m.start()].rstrip().splitlines()
            mark = NOT_RUN.search(before[-1]) if before else None
            out.append(Block(page, text[:m.start()].count("\n") + 1, m.group(1), m.group(2),
                             mark.group(1) if mark else None))
    return out


def substitute(line: str, values: dict) -> str:
    for pattern, repl in SUBSTITUTIONS:
        line = re.sub(pattern, repl.format(**values) if "{" in repl else repl, line)
    return line


def stable(line: str) -> str:
    """A shown output line's stable part: its words before the first one holding a digit or a path."""
    words = []
    for w in line.split():
        if re.search(r"[0-9/]", w):
            break
        words.append(w)
    return " ".join(words)
