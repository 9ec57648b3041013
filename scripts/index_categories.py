"""Add the category index (`sfcn_core.category`) to a model trained before `sfcn train` wrote one: the
descriptors of the model's own training and validation shapes (an ensemble's: those of every member), as
`sfcn train` computes them.

    python scripts/index_categories.py resources/models/psb19.safetensors ../shared/data/psb
    python scripts/index_categories.py runs/coseg/coseg3.safetensors ../shared/data/coseg \
        --others-from resources/models/psb19.safetensors

``--others-from`` adds the training shapes of other models' indices (their descriptors, under their
categories, which this model does not have; the models must read the same input channels of the same
preparation): a mesh nearest to one of them scores low on every category of this model, so that beside
the other bundled model the automatic choice goes to that one (`category.classify` shares each score out
over every category of the index; `category_scores` keeps the model's own).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("dataset", help="the dataset folder the model was trained on")
    parser.add_argument("--others-from", nargs="+", default=[], metavar="MODEL",
                        help="models whose indexed shapes join the index under their own categories")
    args = parser.parse_args()
    from sfcn_core.category import CategoryIndexError, build_index, shape_descriptor, with_others
    from sfcn_core.models import load_model, read_header, save_model
    from sfcn_core.pipeline import network_input, prep_settings_for
    from sfcn_core.prepare import prepare_mesh
    from sfcn_core.read_mesh import load_mesh

    model = load_model(args.model)
    meta = dict(model.metadata)
    # an ensemble's members may have been trained on different shapes (fold models): all of them
    trainings = [m["training"] for m in meta.get("ensemble", [])] or [meta["training"]]
    trained = list(dict.fromkeys(rel for t in trainings for rel in t["train_shapes"] + t["val_shapes"]))
    shapes = [(Path(args.dataset) / rel, rel.split("/", 1)[0]) for rel in trained]
    settings = prep_settings_for(model)
    descriptors, categories, subdivided = [], [], []
    for path, category in tqdm(shapes, desc="descriptors"):
        prepared = prepare_mesh(load_mesh(path), settings)
        descriptors.append(shape_descriptor(network_input(prepared, model), prepared.work_mesh.face_areas))
        categories.append(category)
        subdivided.append(prepared.subdivided)
    index = build_index(descriptors, categories, subdivided=all(subdivided))
    for other in args.others_from:
        _, other_meta = read_header(other)
        for key in ("input_channels", "prep_settings"):
            if other_meta.get(key) != meta.get(key):
                parser.error(f"{other}: its {key} differs from {args.model}'s: its descriptors do not compare")
        try:
            index = with_others(index, other_meta["category_index"], list(model.categories))
        except CategoryIndexError as exc:
            parser.error(f"{other}: {exc}")
    meta["category_index"] = index
    categories, others = index["categories"], index.get("others", [])
    tensors, _ = read_header(args.model)
    save_model(args.model, model.net, meta, half=any(t["dtype"] == "F16" for t in tensors.values()))
    print(f"{args.model}: category index of {len(categories)} shapes over {len(set(categories))} categories "
          f"({len(others)} of them other models'){'; every own shape subdivided' if index.get('subdivided') else ''}")


if __name__ == "__main__":
    main()
