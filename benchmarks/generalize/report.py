"""The final split's rows: one per scored mesh, one per family, and the summary line with the targets
and the paired-bootstrap intervals."""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks.generalize.scoring import (
    decoded_fraction_of,
    fraction,
    median_or_none,
    same_triangle_count,
    vertex_error_cells,
)

HARD_FAMILIES = ("tube", "stairs", "torus")  # single draw >= retrieval, family by family (issue 30)


def mesh_rows(scored) -> list[dict]:
    """One row per scored mesh (``name``: the split): its picked draw's and draw 0's figures, the
    retrieval's, and the ground truth against itself (``self_f1``)."""
    count, ours, single = len(scored.items), scored.ours, scored.single
    rows = []
    for n, h in enumerate(scored.items):
        row_of = n + int(scored.picks[n]) * count
        single_scores = scored.scores[("single", n)] if scored.picks[n] != 0 else scored.scores[("ours", n)]
        rows.append(
            {
                "name": scored.split,
                "index": n,
                "family": h["family"],
                "rotation": h["rotation"],
                "gt_faces": int(len(h["gt"].faces)),
                "decoded": ours[n] is not None,
                "pred_faces": 0 if ours[n] is None else int(ours[n].num_faces),
                "pred_tokens": int(scored.result.lengths[row_of]),
                "ended": bool(scored.result.ended[row_of]),
                "picked_draw": int(scored.picks[n]),
                "draw_chamfers": [
                    round(float(d), 6) if np.isfinite(d) else None for d in scored.distances[n]
                ],
                **{f"model_{k}": v for k, v in scored.scores[("ours", n)].items()},
                "model_vertex_error_cells": vertex_error_cells(ours[n], h["gt"]),
                "single_f1": single_scores["f1"],
                "single_decoded": single[n] is not None,
                "single_vertex_error_cells": vertex_error_cells(single[n], h["gt"]),
                "single_same_triangle_count": same_triangle_count(single[n], h["gt"]),
                **{f"retrieval_{k}": v for k, v in scored.scores[("retrieval", n)].items()},
                "self_f1": scored.scores[("self", n)]["f1"],
                "retrieval_chamfer": h["retrieval_chamfer"],
            }
        )
    return rows


def family_rows(rows: list[dict], ours: list) -> dict:
    """{family: its ``family`` row}, families in order of first appearance."""
    families = dict.fromkeys(r["family"] for r in rows)
    out = {}
    for family in families:
        sub = [r for r in rows if r["family"] == family]
        out[family] = dict(
            name="family",
            family=family,
            meshes=len(sub),
            model_median_f1=median_or_none([r["model_f1"] for r in sub]),
            retrieval_median_f1=median_or_none([r["retrieval_f1"] for r in sub]),
            single_draw_median_f1=median_or_none([r["single_f1"] for r in sub]),
            model_median_cd=median_or_none([r["model_cd"] for r in sub]),
            retrieval_median_cd=median_or_none([r["retrieval_cd"] for r in sub]),
            model_median_nc=median_or_none([r["model_nc"] for r in sub]),
            retrieval_median_nc=median_or_none([r["retrieval_nc"] for r in sub]),
            single_draw_median_vertex_error_cells=median_or_none(
                [r["single_vertex_error_cells"] for r in sub]
            ),
            single_draw_same_triangle_count=fraction([r["single_same_triangle_count"] for r in sub]),
            decoded_fraction=decoded_fraction_of(
                [ours[n] for n, r in enumerate(rows) if r["family"] == family]
            ),
        )
    return out


def summary(
    rows, families: dict, scored, choices, args, split_row, source, bank_size, train, started
) -> dict:
    """The ``generalize_summary`` line: medians, the targets, the paired-bootstrap 90 % intervals of
    median(model F1) − median(retrieval F1), the choices, timings and the training curve's ends.
    ``train``: (seconds | None, stopped by the cap); ``started``: ``time.perf_counter()`` at start."""
    from sato_jax.eval.bootstrap import paired_median_difference_ci
    from sato_jax.eval.pictures import read_metrics_jsonl

    train_seconds, capped = train
    series = read_metrics_jsonl(os.path.join(args.workdir, "metrics.jsonl"))[0]
    eval_curve = series.get("eval_loss")
    train_curve = series.get("loss")
    eval_name = "validation" if source.cfg.num_validation else "heldout"  # what the trainer evaluated
    model_f1 = [r["model_f1"] for r in rows]
    single_f1 = [r["single_f1"] for r in rows]
    retrieval_f1 = [r["retrieval_f1"] for r in rows]
    model_median, single_median, retrieval_median = map(median_or_none, (model_f1, single_f1, retrieval_f1))
    decoded_fraction = float(np.mean([r["decoded"] for r in rows]))
    single_decoded = float(np.mean([r["single_decoded"] for r in rows]))

    def ci(values):
        low, high = paired_median_difference_ci(
            values, retrieval_f1, resamples=args.bootstrap_resamples, seed=args.seed
        )
        return [round(low, 4), round(high, 4)]

    single_ci, best_ci = ci(single_f1), ci(model_f1)
    hard = [f for f in HARD_FAMILIES if f in families]
    single_target = bool(
        single_median >= retrieval_median + 0.05 and single_ci[0] > 0 and single_decoded >= 0.95
    )
    best_target = bool(model_median >= retrieval_median + 0.15 and decoded_fraction >= 0.95)
    family_target = all(
        families[f]["single_draw_median_f1"] >= families[f]["retrieval_median_f1"] for f in hard
    )
    result = scored.result
    return {
        "name": "generalize_summary",
        "scored_split": scored.split,
        "model_median_f1": model_median,
        "retrieval_median_f1": retrieval_median,
        "decoded_fraction": round(decoded_fraction, 4),
        "target_met": bool(single_target and best_target and family_target),
        "single_draw_target_met": single_target,
        "best_of_target_met": best_target,
        "family_target_met": family_target,
        "best_of": choices.best_of,
        "single_draw_median_f1": single_median,
        "single_draw_diff_ci": single_ci,
        "best_of_diff_ci": best_ci,
        "bootstrap_resamples": args.bootstrap_resamples,
        "single_draw_mean_f1": round(float(np.mean(single_f1)), 4),
        "single_draw_decoded_fraction": round(single_decoded, 4),
        "family_single_vs_retrieval": {
            f: [families[f]["single_draw_median_f1"], families[f]["retrieval_median_f1"]] for f in hard
        },
        "model_median_cd": median_or_none([r["model_cd"] for r in rows]),
        "retrieval_median_cd": median_or_none([r["retrieval_cd"] for r in rows]),
        "model_median_nc": median_or_none([r["model_nc"] for r in rows]),
        "retrieval_median_nc": median_or_none([r["retrieval_nc"] for r in rows]),
        "model_mean_f1": round(float(np.mean(model_f1)), 4),
        "retrieval_mean_f1": round(float(np.mean(retrieval_f1)), 4),
        "self_f1_min": min(r["self_f1"] for r in rows),
        "heldout_meshes": len(rows),
        "families": len(families),
        "eval_points": args.eval_points,
        "f1_points": args.f1_points,
        "temperature": choices.temperature,
        "top_p": choices.top_p,
        "checkpoint_step": int(choices.step),
        "retrieval_shortlist": choices.shortlist,
        "shortlist_converged": choices.converged,
        "generated_tokens": result.generated_tokens,
        "generation_seconds": round(result.seconds, 2),
        "tokens_per_s_batch": round(result.generated_tokens / max(result.seconds, 1e-9), 1),
        "batch": len(rows) * choices.best_of,
        "retrieval_bank": bank_size,
        "selection_seconds": round(choices.seconds, 1),
        "retrieval_seconds": round(scored.retrieval_seconds, 1),
        "score_seconds": round(scored.score_seconds, 1),
        "train_seconds": None if train_seconds is None else round(train_seconds, 1),
        "train_capped": capped,
        "train_malloc_hugepages": None if args.skip_train else args.malloc_hugepages == "on",
        "total_seconds": round(time.perf_counter() - started, 1),
        "final_step": None if train_curve is None else int(train_curve[-1, 0]),
        "final_train_loss": None if train_curve is None else round(float(train_curve[-1, 1]), 4),
        "eval_loss_split": eval_name,
        f"first_{eval_name}_loss": None if eval_curve is None else round(float(eval_curve[0, 1]), 4),
        f"final_{eval_name}_loss": None if eval_curve is None else round(float(eval_curve[-1, 1]), 4),
        f"min_{eval_name}_loss": None if eval_curve is None else round(float(eval_curve[:, 1].min()), 4),
        "min_heldout_train_param_distance": split_row["min_heldout_train_param_distance"],
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }
