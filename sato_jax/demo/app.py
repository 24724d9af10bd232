"""The Gradio page: a Generate tab and a Tokenize tab over :mod:`sato_jax.demo.actions`.

Gradio's queue runs the requests (two generations at once, each session with its own files and
its own Stop flag); a bad upload is a ``gr.Error`` with the action's one-line message, and the
server keeps serving. The generate action is the API endpoint ``/generate``: its first input is
the uploaded file, every other input has a default, and its first output is the OBJ file.

Gradio's Model3D draws nothing when a generator (a streaming handler) sets it, so the handlers
are plain functions and progress goes through ``gr.Progress`` (tokens so far, tokens/s).

Gradio is optional (requirements-demo.txt), so it is imported inside the functions; no
``from __future__ import annotations`` here: Gradio reads the handlers' annotations
(``gr.Request``) as objects to know what to inject.
"""

import pathlib
import threading
import uuid

from . import actions

GENERATE_CONCURRENCY = 2  # sessions generating at once (the model is shared, read-only)
CSS = "#gen-status, #tok-status {min-height: 4em}"


def theme():
    """Gradio's default theme with system fonts only: the page must work offline (the default
    theme asks for web fonts)."""
    import gradio as gr

    return gr.themes.Default(
        font=["ui-sans-serif", "system-ui", "sans-serif"], font_mono=["ui-monospace", "monospace"]
    )


class StopFlags:
    """One Stop flag per browser session (Gradio's session hash): Stop ends only its own run."""

    def __init__(self):
        self._flags: dict[str, threading.Event] = {}
        self._lock = threading.Lock()

    def fresh(self, session: str) -> threading.Event:
        with self._lock:
            flag = self._flags[session] = threading.Event()
        return flag

    def set(self, session: str) -> None:
        with self._lock:
            flag = self._flags.get(session)
        if flag is not None:
            flag.set()


def _session(request) -> str:
    """The browser session of a Gradio request ("api" for a client that has none)."""
    return getattr(request, "session_hash", None) or "api"


def build_app(model: actions.LoadedModel, out_root: pathlib.Path):
    """The page (a gr.Blocks) for ``model``; each request writes its files in its own folder of ``out_root``."""
    import gradio as gr

    cfg = model.cfg
    stops = StopFlags()

    def generate(
        upload,
        mode,
        uv,
        temperature,
        top_p,
        best_of,
        max_tokens,
        seed,
        request: gr.Request = None,
        progress=gr.Progress(),  # noqa: B008 - how Gradio injects a progress tracker
    ):
        """Generate a mesh for the uploaded mesh or point cloud → (OBJ path, message, metrics
        markdown, GLB path, UV picture, input view, output view)."""
        stop = stops.fresh(_session(request))
        options = actions.GenerateOptions(
            mode=mode or None,
            uv=uv,
            temperature=temperature,
            top_p=top_p,
            best_of=int(best_of or 1),
            max_tokens=int(max_tokens) if max_tokens else None,
            seed=int(seed or 0),
        )
        try:
            got = actions.run_generate(
                model,
                upload,
                options,
                out_root / uuid.uuid4().hex,
                progress=lambda fraction, text: progress(fraction, desc=text),
                stop=stop,
                warn=lambda line: gr.Warning(line),
            )
        except actions.DemoInputError as err:
            raise gr.Error(str(err), duration=None) from None
        view = lambda p: None if p is None else str(p)  # noqa: E731
        return (
            str(got.obj),
            got.message,
            actions.metrics_table(got.metrics),
            view(got.glb),
            view(got.uv_picture),
            view(got.input_view),
            view(got.output_view),
        )

    def stop(request: gr.Request = None):
        stops.set(_session(request))

    def tokenize(upload, progress=gr.Progress()):  # noqa: B008 - as above
        progress(0.0, desc="tokenizing")
        try:
            got = actions.run_tokenize(cfg, upload, out_root / uuid.uuid4().hex)
        except actions.DemoInputError as err:
            raise gr.Error(str(err), duration=None) from None
        return actions.tokenize_table(got.rows), str(got.picture), got.message

    with gr.Blocks(title="SATO demo", analytics_enabled=False) as page:
        gr.Markdown(
            f"## SATO — Strips as Tokens\nCheckpoint `{model.workdir}` · default budget "
            f"{model.default_max_tokens} tokens · the first run of a budget / K / UV setting compiles "
            "the sampler (the progress line says so)."
        )
        with gr.Tab("Generate"):
            with gr.Row():
                with gr.Column(scale=1, min_width=280):
                    upload = gr.File(
                        label="mesh (.obj .glb .gltf .ply .stl .off) or point cloud (.ply, .npy [P, 6])",
                        elem_id="gen-input",
                    )
                    with gr.Row():
                        go = gr.Button("Generate", variant="primary", elem_id="gen-go")
                        halt = gr.Button("Stop", variant="stop", elem_id="gen-stop")
                    status = gr.Markdown("upload a file, then Generate", elem_id="gen-status")
                    mode = gr.Radio(["tri", "quad"], value=cfg.data.mode, label="faces")
                    uv = gr.Checkbox(value=cfg.data.uv, label="UV islands")
                    temperature = gr.Slider(
                        0.0, 1.5, value=cfg.sampling.temperature, step=0.05, label="temperature (0 = greedy)"
                    )
                    top_p = gr.Slider(0.05, 1.0, value=cfg.sampling.top_p, step=0.01, label="top-p")
                    best_of = gr.Slider(
                        1, 8, value=1, step=1, label="best of K (keep the draw nearest to the input cloud)"
                    )
                    max_tokens = gr.Number(
                        value=model.default_max_tokens,
                        precision=0,
                        label="token budget",
                        elem_id="gen-budget",
                    )
                    seed = gr.Number(value=0, precision=0, label="seed")
                with gr.Column(scale=2):
                    with gr.Row():
                        input_view = gr.Model3D(
                            label="input", clear_color=(1, 1, 1, 1), height=360, elem_id="view-input"
                        )
                        output_view = gr.Model3D(
                            label="generated (colour = UV island)",
                            clear_color=(1, 1, 1, 1),
                            height=360,
                            elem_id="view-output",
                        )
                    with gr.Row():
                        uv_picture = gr.Image(
                            label="UV layout (render --uv)", type="filepath", height=300, elem_id="uv-picture"
                        )
                        with gr.Column():
                            metrics = gr.Markdown("metrics against the input mesh", elem_id="gen-metrics")
                            obj_file = gr.File(label="OBJ (quads, vt per island)", elem_id="gen-obj")
                            glb_file = gr.File(label="GLB (TEXCOORD_0)", elem_id="gen-glb")
            go.click(
                generate,
                [upload, mode, uv, temperature, top_p, best_of, max_tokens, seed],
                [obj_file, status, metrics, glb_file, uv_picture, input_view, output_view],
                api_name="generate",
                concurrency_limit=GENERATE_CONCURRENCY,
                show_progress_on=[status],
            )
            halt.click(stop, None, None, queue=False, api_name="stop")
        with gr.Tab("Tokenize"):
            with gr.Row():
                with gr.Column(scale=1, min_width=280):
                    tok_upload = gr.File(label="mesh", elem_id="tok-input")
                    tok_go = gr.Button("Tokenize", variant="primary", elem_id="tok-go")
                    tok_status = gr.Markdown(elem_id="tok-status")
                with gr.Column(scale=2):
                    tok_table = gr.Dataframe(
                        headers=[title for _, title in actions.TOKENIZE_COLUMNS],
                        interactive=False,
                        elem_id="tok-table",
                    )
                    tok_picture = gr.Image(
                        label="strips and UV islands", type="filepath", elem_id="tok-picture"
                    )
            tok_go.click(
                tokenize,
                [tok_upload],
                [tok_table, tok_picture, tok_status],
                api_name="tokenize",
                show_progress_on=[tok_status],
            )
    return page
