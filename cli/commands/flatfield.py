"""`flatfield`: per-pixel gain maps from the take's flat-field cards."""
from __future__ import annotations



def cmd_flatfield(args) -> int:
    from ...core.footage.flat_field import compute_flat_fields, flat_field_path
    from ...core.footage.take import load_take

    take = load_take(args.take)
    maps = compute_flat_fields(take, offset=args.model, cameras=args.camera or None)
    for name, gm in maps.items():
        r = gm.report
        line = (f"  {name}: {r['n_gray']}+{r['n_white']} cards, model {r['model']}, fixed pattern "
                f"{100 * r['injected_fixed_pattern']:.2f} % -> expected residual "
                f"{100 * r['expected_residual_fixed_pattern']:.3f} %")
        if "truth" in r:
            line += f" (measured against truth: {100 * r['truth']['residual_fixed_pattern']:.3f} %)"
        if r["expected_residual_fixed_pattern"] > r["target_residual"]:
            line += f"; {r['cards_for_target']} cards of each kind would reach {100 * r['target_residual']:.1f} %"
        print(line)
    print(f"wrote {flat_field_path(take, next(iter(maps))).parent}")
    return 0


def add_parser(sub) -> None:
    ff = sub.add_parser("flatfield", help="estimate each camera's per-pixel gain map from its flat-field cards",
                        description="Estimate per-pixel gain from the gray and white card images named in "
                                    "take.toml and store it under TAKE/analysis/flat_field/.")
    ff.add_argument("take")
    ff.add_argument("--model", default="auto", choices=["auto", "uniform", "per_pixel"],
                    help="dark-offset model: one offset for the sensor, per pixel (white - gray), or chosen from "
                         "the cards' noise (default)")
    ff.add_argument("--camera", action="append", help="only this camera (repeatable)")
    ff.set_defaults(func=cmd_flatfield)
