"""``python -m sato_jax.demo --checkpoint WORKDIR [--step N] [--host 127.0.0.1] [--port 7860]``.

Loads the checkpoint once, then serves the Gradio page (docs/demo.md) until interrupted. Prints
one ``ready: URL`` line when the page is served. Gradio is optional for the package: without it
this says how to install it (``pip install -r requirements-demo.txt``) and exits 2.
"""

from __future__ import annotations

import argparse
import atexit
import os
import pathlib
import shutil
import sys
import tempfile
import time

from sato_jax.cli_help import DefaultsHelpFormatter

INSTALL_HINT = "pip install -r requirements-demo.txt"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m sato_jax.demo",
        description="A web page for a trained SATO checkpoint: generate from an uploaded mesh or point "
        "cloud (progress, Stop, 3-D views, UV layout, metrics, OBJ/GLB downloads) and tokenize meshes.",
    )
    p.add_argument(
        "--checkpoint", required=True, metavar="WORKDIR", help="training workdir (config.yaml + checkpoints/)"
    )
    p.add_argument(
        "--step", type=int, default=None, help="checkpoint step (default: the newest complete one)"
    )
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=7860, help="port (default 7860)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 1 <= args.port <= 65535:  # said before the model loads, not as bind()'s OverflowError after
        parser.error(f"--port must be in [1, 65535], got {args.port}")
    started = time.perf_counter()
    os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # offline: no telemetry calls
    try:
        import gradio  # noqa: F401 - only to say how to install it when it is missing
    except ImportError:
        print(f"error: the demo needs gradio, which is not installed: {INSTALL_HINT}", file=sys.stderr)
        return 2
    from sato_jax.demo.actions import load_model
    from sato_jax.demo.app import CSS, build_app, theme
    from sato_jax.sampling.checkpoint import InferenceCheckpointError

    try:
        model = load_model(args.checkpoint, args.step)
    except InferenceCheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out_root = pathlib.Path(tempfile.mkdtemp(prefix="sato_demo."))
    atexit.register(shutil.rmtree, out_root, ignore_errors=True)
    page = build_app(model, out_root)
    page.queue()
    try:
        page.launch(
            server_name=args.host,
            server_port=args.port,
            prevent_thread_lock=True,
            allowed_paths=[str(out_root)],
            theme=theme(),
            css=CSS,
            quiet=True,
        )
    except OSError as err:  # the port is taken, or the address cannot be bound
        print(f"error: cannot serve on {args.host}:{args.port}: {err}", file=sys.stderr)
        return 2
    wall, cpu = time.perf_counter() - started, time.process_time()  # cpu: this process's, all threads
    print(f"ready: http://{args.host}:{args.port}/ ({wall:.1f} s, {cpu:.1f} s CPU)", flush=True)
    try:
        page.block_thread()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
