"""``python -m sato_jax.demo --checkpoint WORKDIR``: a Gradio page for a trained model (docs/demo.md).

- `views`:   GLB files for the page's 3-D viewers (faces coloured by UV island, a cloud as dots).
- `actions`: what the page's buttons do, without Gradio: generate (the `generate` CLI's functions,
             metrics as `evaluate` computes them, the picture of `render --uv`) and tokenize (the
             `tokenizer` CLI's row per mode, a picture of the strips and islands).
- `app`:     the Gradio Blocks page (Gradio is imported only here and by the CLI).
- `__main__`: the command line.
"""
