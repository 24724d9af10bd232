"""Generalisation proof (issues #18, #30): parametric meshes from their point clouds vs retrieval.

    python -m benchmarks.generalize [--config configs/generalize.yaml] [--workdir runs/generalize]
                                    [--train-minutes 60] [--skip-train] [--final-split heldout]

1. Trains ``configs/generalize.yaml`` with ``python -m sato_jax.train`` (parametric families,
   :mod:`sato_jax.data.parametric`; the trainer's eval split is the *validation* split, so
   ``metrics.jsonl`` holds the validation loss curve). ``--train-minutes`` is a hard wall-clock
   cap: past it the trainer gets SIGTERM, saves a checkpoint and stops.
2. Checks the three splits in code: every training, held-out and validation parameter vector obeys
   its strata rule; reports the nearest training vector of each held-out and validation one.
3. Chooses on the validation split, never on held-out (``select_*`` rows): the retrieval shortlist
   (the smallest whose widening no longer moves the median F1 by more than
   ``--shortlist-tolerance``), the sampling temperature and top-p, the checkpoint, and K of
   best-of-K. A value given on the command line is used as is and not chosen.
4. Scores the held-out split once with those choices: for each held-out mesh (a seeded quarter
   turn, normalized, written as OBJ) samples its condition cloud from the file the way
   ``python -m sato_jax.generate --input`` does, draws K sequences per cloud in one batch, keeps the
   draw whose surface is nearest to the input cloud (Chamfer; the input only, as ``generate
   --best-of`` does) and scores it, and draw 0 alone (the single-draw score), against the ground
   truth (CD, NC, HD from ``--eval-points`` samples per side; F1 at 0.003 from its own
   ``--f1-points`` samples, enough that the ground truth against itself scores ``self_f1`` >= 0.97).
5. Retrieval baseline, same clouds: the training mesh (any of its 4 quarter turns, the
   augmentations the model trained on) nearest to the cloud by Chamfer distance — a 128-point
   Chamfer over the whole bank, then exact Chamfer with the full cloud on the shortlist.
6. Paired bootstrap 90 % intervals of median(model F1) − median(retrieval F1) over the scored
   meshes, for the single draw and for best-of-K.

stdout: JSON lines — ``split_check``, ``select_shortlist`` / ``select_sampling`` /
``select_checkpoint`` / ``select_best_of`` rows (validation), one ``heldout`` row per scored mesh,
``family`` rows, last ``generalize_summary``. A held-out row's ``*_vertex_error_cells`` is the
median distance from each output vertex to the nearest ground-truth vertex in grid cells (F1's τ is
1.5). The ``select_sampling`` / ``select_checkpoint`` rows carry per-family validation figures
(F1, vertex error, triangle-count match) and the ``select_shortlist`` rows retrieval's, so
``--checkpoint-plot`` draws each family's validation curve over the checkpoints against its
retrieval level — where a family stands and whether it is still rising. ``--grid`` /
``--loss-plot`` / ``--faces-plot`` / ``--checkpoint-plot`` write the pictures. ``--final-split
validation`` scores the validation split in step 4 instead (explore without touching held-out).

Modules, in the order a run uses them: :mod:`~benchmarks.generalize.cli` (the arguments, training,
the order of the stages), :mod:`~benchmarks.generalize.splits` (the strata check, the scored meshes
and their clouds), :mod:`~benchmarks.generalize.retrieval` (the baseline),
:mod:`~benchmarks.generalize.draws` (the model's samples and the best-of-K pick),
:mod:`~benchmarks.generalize.scoring` (metrics and the figures rows report),
:mod:`~benchmarks.generalize.selection` (each ``select_*`` choice on validation),
:mod:`~benchmarks.generalize.stages` (all choices, then the one final scoring),
:mod:`~benchmarks.generalize.report` (the final split's rows and summary),
:mod:`~benchmarks.generalize.pictures`. Beside a run, on its workdir: :mod:`~benchmarks.generalize.sweep`
(one parameter across its strata, new meshes) and :mod:`~benchmarks.generalize.redraw` (a finished
run's pictures from its lines and files, nothing rescored).
"""
