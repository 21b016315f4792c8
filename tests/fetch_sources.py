"""Local stand-ins for Objaverse-XL's hosts, reached through objaverse.xl's own code paths (no internet).

- GitHub: bare repositories ``BASE/github/ORG/REPO.git`` and a gitconfig (``GIT_CONFIG_GLOBAL``) whose
  ``url.<base>.insteadOf`` rewrites ``https://github.com/`` to them, so the package's
  ``git clone --depth 1 https://github.com/ORG/REPO.git`` really clones; LFS files are pushed with
  git-lfs's own file:// transfer, so the package's ``git lfs pull`` really fetches them.
- Direct URLs (Smithsonian's fileIdentifier is the file's URL): a loopback HTTP server on 127.0.0.1
  serving a folder, optionally slowly (to kill a run mid-transfer).

Used by tests/test_fetch_objaverse.py and benchmarks/fetch.py.
"""

from __future__ import annotations

import hashlib
import http.server
import os
import subprocess
import threading
import time
from pathlib import Path


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def git_env(base: Path) -> dict[str, str]:
    """Environment that makes git reach BASE/github for https://github.com/ (set it before fetching)."""
    cfg = base / "gitconfig"
    if not cfg.exists():
        cfg.write_text(f'[url "file://{(base / "github").resolve()}/"]\n\tinsteadOf = https://github.com/\n'
                       "[user]\n\tname = mov3d tests\n\temail = tests@mov3d.invalid\n"
                       "[init]\n\tdefaultBranch = main\n")
    return {"GIT_CONFIG_GLOBAL": str(cfg), "GIT_CONFIG_NOSYSTEM": "1", "GIT_TERMINAL_PROMPT": "0",
            "NO_PROXY": "127.0.0.1,localhost", "no_proxy": "127.0.0.1,localhost"}


def _git(args: list[str], cwd: Path, env: dict) -> str:
    out = subprocess.run(["git", *args], cwd=cwd, env={**os.environ, **env}, check=True, capture_output=True, text=True)
    return out.stdout.strip()


def make_repo(base: Path, org: str, repo: str, files: dict[str, bytes], lfs: dict[str, bytes] | None = None,
              lfs_pointer_only: bool = False) -> str:
    """A repository reachable as https://github.com/ORG/REPO.git; returns its commit hash.

    ``lfs`` files are stored with git-lfs (their objects pushed to the bare repository); with
    ``lfs_pointer_only`` only the pointers are committed, so a later ``git lfs pull`` fails.
    """
    env = git_env(base)
    src = base / "src" / org / repo
    src.mkdir(parents=True)
    _git(["init", "-q"], src, env)
    for rel, data in files.items():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_bytes(data)
    if lfs:
        (src / ".gitattributes").write_text("".join(f"{p} filter=lfs diff=lfs merge=lfs -text\n" for p in lfs))
        if lfs_pointer_only:
            for rel, data in lfs.items():
                (src / rel).write_text(f"version https://git-lfs.github.com/spec/v1\noid sha256:{sha256_bytes(data)}\n"
                                       f"size {len(data)}\n")
        else:
            _git(["lfs", "install", "--local"], src, env)
            for rel, data in lfs.items():
                (src / rel).parent.mkdir(parents=True, exist_ok=True)
                (src / rel).write_bytes(data)
    _git(["add", "-A"], src, env)
    _git(["commit", "-q", "-m", "objects"], src, env)
    bare = base / "github" / org / f"{repo}.git"
    bare.parent.mkdir(parents=True, exist_ok=True)
    _git(["init", "-q", "--bare", str(bare)], src, env)
    _git(["remote", "add", "origin", f"https://github.com/{org}/{repo}.git"], src, env)
    _git(["push", "-q", "origin", "HEAD:main"], src, env)
    return _git(["rev-parse", "HEAD"], src, env)


def github_id(org: str, repo: str, commit: str, path: str) -> str:
    """Objaverse-XL's fileIdentifier of a GitHub file."""
    return f"https://github.com/{org}/{repo}/blob/{commit}/{path}"


class LoopbackServer:
    """``with LoopbackServer(folder) as srv: srv.url("x.glb")`` - HTTP on 127.0.0.1; ``srv.requests`` lists paths.

    ``chunk_delay`` > 0 sends each body in 8 chunks with that pause between them.
    """

    def __init__(self, folder: Path, chunk_delay: float = 0.0):
        self.folder = Path(folder)
        self.chunk_delay = chunk_delay
        self.requests: list[str] = []
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 - http.server's name
                name = self.path.lstrip("/")
                server.requests.append(name)
                path = server.folder / name
                if not path.is_file():
                    self.send_error(404)
                    return
                data = path.read_bytes()
                self.send_response(200)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                step = max(1, len(data) // 8)
                for i in range(0, len(data), step):
                    self.wfile.write(data[i:i + step])
                    self.wfile.flush()
                    if server.chunk_delay:
                        time.sleep(server.chunk_delay)

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def url(self, name: str) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/{name}"

    def __enter__(self) -> "LoopbackServer":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
