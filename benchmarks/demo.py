"""The demo page's targets, measured against a real server: readiness, first progress, two sessions.

    python -m benchmarks.demo [--checkpoint WORKDIR] [--budget 2000]

Starts ``python -m sato_jax.demo`` on WORKDIR (default: a tiny checkpoint trained here for 2
steps, tests/train_helpers.py's smallest model) and drives it through ``gradio_client`` (the
page's own API, the same queue and handlers as a browser). One strict-JSON object per line:

Each figure: one untimed warm-up, then ``--repeats`` timed runs as median / min / max
(docs/benchmarks.md); the warm-up generation is the one that compiles, reported on its own.

* ``ready``: seconds from starting the process to its ``ready:`` line and to the first HTTP 200
  of the page (target: <= 10 s with a small checkpoint), the CPU seconds the server had used by
  then (about its wall time on an idle machine) and the load average at the start.
* ``first_progress_compiling`` (the warm-up) and ``first_progress`` (compiled): seconds from
  submitting a ``budget``-token generation to the first progress update that reports tokens
  ("generating: N / budget") and to the result, with the first progress texts seen (the
  compiling run announces "compiling"); target: compiled first token progress <= 5 s.
* ``two_sessions``: two clients generating at once from different meshes: wall seconds until
  both have their result, and whether every one got its own OBJ (named after its input).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats
from sato_jax.cli_help import DefaultsHelpFormatter

REPO = pathlib.Path(__file__).resolve().parents[1]
SMALL_MODEL = [  # tests/train_helpers.py's SMALL_RUN
    "model.levels=[1]", "model.shortening=[]", "model.width=32", "model.encoder.width=32",
    "model.encoder.num_latents=8", "model.encoder.num_layers=0", "data.window=32", "data.num_points=16",
    "data.procedural.num_meshes=16", "data.eval_fraction=0.25", "train.batch_size=2",
    "train.warmup_steps=2", "train.eval_every=0", "checkpoint.every=0", "train.steps=2",
]  # fmt: skip


def train_tiny(workdir: pathlib.Path) -> None:
    cmd = [sys.executable, "-m", "sato_jax.train", "--config", "configs/tiny.yaml", "--workdir", str(workdir)]
    cmd += ["--no-tensorboard", "--no-progress", *[f"--set={s}" for s in SMALL_MODEL]]
    subprocess.run(cmd, cwd=REPO, check=True, capture_output=True)


def start_server(workdir, port: int):
    """(process, seconds to its ready line, its CPU seconds then, seconds to the page's first HTTP 200)."""
    start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sato_jax.demo", "--checkpoint", str(workdir), "--port", str(port)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    for line in proc.stdout:
        if line.startswith("ready: "):
            break
    ready = time.perf_counter() - start
    cpu = float(line.rsplit(", ", 1)[1].split()[0])  # "ready: URL (W s, C s CPU)"
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()  # drain
    url = f"http://127.0.0.1:{port}/"
    while True:
        try:
            if urllib.request.urlopen(url, timeout=5).status == 200:
                break
        except OSError:
            if proc.poll() is not None:
                raise RuntimeError("the demo server exited before serving the page") from None
            time.sleep(0.05)
    return proc, ready, cpu, time.perf_counter() - start


def timed_generation(url: str, mesh: pathlib.Path, budget: int, seed: int = 0) -> dict:
    """Submit one generation; watch its progress until the result."""
    from gradio_client import Client, handle_file

    client = Client(url, verbose=False)
    start = time.perf_counter()
    job = client.submit(handle_file(str(mesh)), max_tokens=budget, seed=seed, api_name="/generate")
    texts, first_tokens = [], None
    while not job.done():
        for unit in job.status().progress_data or []:
            text = unit.desc or ""
            if text and (not texts or texts[-1] != text):
                texts.append(text)
            if first_tokens is None and text.startswith("generating:"):
                first_tokens = time.perf_counter() - start
        time.sleep(0.02)
    result = job.result()
    return {
        "first_token_progress_s": first_tokens,
        "result_s": time.perf_counter() - start,
        "progress_seen": texts[:3],
        "obj": pathlib.Path(result[0]).name,
        "message": result[1].split("  \n")[-1],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.demo",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--checkpoint", default=None, help="workdir (default: train a tiny one for 2 steps)")
    p.add_argument("--budget", type=int, default=2000, help="tokens per generation (default 2000)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs of each figure (>= 3; default 3)")
    p.add_argument(
        "--port", type=int, default=7871, help="port the benchmark serves the demo on (default 7871)"
    )
    args = p.parse_args(argv)
    require_repeats(p, args.repeats)
    from sato_jax.data.procedural import generate
    from sato_jax.mesh import write_mesh

    with tempfile.TemporaryDirectory(prefix="sato_bench_demo.") as tmp:
        tmp = pathlib.Path(tmp)
        workdir = args.checkpoint or tmp / "run"
        if args.checkpoint is None:
            train_tiny(workdir)
        meshes = [write_mesh(tmp / f"{f}.obj", generate(f, 0)) for f in ("rounded_box", "stairs")]
        load = os.getloadavg()[0]
        starts = []
        for i in range(1 + args.repeats):  # start 0: the untimed warm-up (file caches)
            proc, ready, cpu, page = start_server(workdir, args.port)
            if i < args.repeats:
                proc.terminate()
                proc.wait(timeout=30)
            if i:
                starts.append((ready, cpu, page))
        try:
            emit(
                section="ready",
                **stats(r for r, _, _ in starts).fields("ready_line_s", 2),
                **stats(c for _, c, _ in starts).fields("cpu_s", 2),
                **stats(h for _, _, h in starts).fields("page_http_200_s", 2),
                load_average=load,
            )
            url = f"http://127.0.0.1:{args.port}/"
            compile_run = timed_generation(url, meshes[0], args.budget)  # the warm-up: it compiles
            emit(section="first_progress_compiling", budget=args.budget, **compile_run)
            runs = [timed_generation(url, meshes[0], args.budget) for _ in range(args.repeats)]
            emit(
                section="first_progress",
                budget=args.budget,
                **stats(r["first_token_progress_s"] for r in runs).fields("first_token_progress_s", 3),
                **stats(r["result_s"] for r in runs).fields("result_s", 2),
                progress_seen=runs[0]["progress_seen"],
                message=runs[0]["message"],
            )
            walls, own = [], []
            for _ in range(args.repeats):
                results = [None, None]

                def one(i, results=results):
                    results[i] = timed_generation(url, meshes[i], args.budget, seed=i)

                threads = [threading.Thread(target=one, args=(i,)) for i in range(2)]
                begin = time.perf_counter()
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                walls.append(time.perf_counter() - begin)
                own += [r is not None and r["obj"] == f"{m.stem}_sato.obj" for r, m in zip(results, meshes)]
            emit(
                section="two_sessions",
                budget=args.budget,
                **stats(walls).fields("wall_s", 2),
                own_results=own,
                all_finished_with_their_own=all(own),
                load_average=os.getloadavg()[0],
            )
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
