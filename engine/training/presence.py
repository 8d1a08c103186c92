"""The roof network's presence head (engine.nets.roofnet.PresenceHead): whether a building stands at the centre
of a photo at all, trained apart on the frozen network so that its mask and roof stay as they were.

    python -m engine train-presence --data data/roofgraph --real-data ../shared/realworld-train --out DIR

It reads ``presence_features`` under TRAINING_SYMMETRIES random symmetries of each photo (the reading averages
the head's probability over all eight): buildings are the prepared training split and the real tiles' building
crops of every source but the held-out ones (framed, wide and cut as users cut them, RGB and 16-bit single
band); no-building images are crops of those tiles with no building near their centre and drawn ones (noise,
grass, road, water), as engine.training.roofnet.load_real_set gives them. The operating point
(``config.presence_threshold``) is the highest THRESHOLD_STEP step that refuses at most VALIDATION_REFUSALS of
the validation split and HELD_OUT_REFUSALS of the held-out sources' buildings, read as the reading reads them;
what it refuses of the held-out sources' no-building crops is reported beside it. The network, its head and
threshold are written to DIR/roofnet.pt (atomically) with those figures in its ``extra``.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ..errors import EngineError
from ..nets.checkpoints import read_roofnet, save_roofnet
from ..nets.roofnet import PresenceHead, RoofNet, network_inputs, presence_features

TRAINING_SYMMETRIES = 2  # random symmetries per photo in the head's training features
REAL_BUILDINGS = 3000  # real building crops drawn for the head (of about 9,000), to bound the features' cost
DATASET_BUILDINGS = 1500  # prepared training photos drawn for it
VALIDATION_REAL = 300  # held-out sources' buildings (and as many no-building crops) for the operating point
VALIDATION_REFUSALS = 0.01  # the share of the validation split it may refuse (#39's bound)
# The share of the held-out sources' building crops it may refuse. #39 asks 1 % of real houses, but 1 % of these
# (tiny, blurred satellite houses of Rio) score under 0.01, so 1 % would refuse nothing; at 2.5 % every house of
# ../shared/realworld is kept with a margin (docs/results.md, "No building").
HELD_OUT_REFUSALS = 0.025
THRESHOLD_STEP = 0.01
STEPS, LR, WEIGHT_DECAY = 3000, 3e-3, 1e-3
BATCH = 32  # photos per forward pass


def features_of(roofnet: RoofNet, images: torch.Tensor, symmetries: list[tuple[int, bool]]) -> torch.Tensor:
    """``presence_features`` of letterboxed uint8 images (N, 3, S, S), image ``i`` turned by ``symmetries[i]``."""
    from ..roof.reading import turned

    rows = []
    with torch.no_grad():
        for start in range(0, len(images), BATCH):
            chunk = images[start:start + BATCH].float() / 255.0
            chunk = torch.stack([turned(image, symmetry) for image, symmetry in
                                 zip(chunk, symmetries[start:start + BATCH])])
            skips = roofnet.encode(network_inputs(chunk, None, roofnet.config.resolution))
            rows.append(presence_features(skips[-1], roofnet.decode(skips)["mask"]))
    return torch.cat(rows)


def fit_head(features: torch.Tensor, labels: torch.Tensor, channels: int, seed: int) -> PresenceHead:
    """A PresenceHead fit to (features, labels 1 building / 0 none), each class weighed to half the loss."""
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    head = PresenceHead(channels)
    head.mean.copy_(features.mean(0))
    head.std.copy_(features.std(0).clamp_min(1e-6))
    weights = torch.where(labels > 0, 0.5 / labels.sum(), 0.5 / (1 - labels).sum()) * len(labels)
    optimiser = torch.optim.AdamW(head.parameters(), lr=LR, weight_decay=WEIGHT_DECAY)
    for _ in range(STEPS):
        rows = torch.randint(len(labels), (256,), generator=generator)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(head(features[rows]), labels[rows],
                                                                    weight=weights[rows])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return head.eval()


def operating_point(building_scores: list[tuple[np.ndarray, float]]) -> float:
    """The highest THRESHOLD_STEP step under which at most its share of each (buildings' presences, share)
    falls."""
    allowed = min(np.quantile(scores, share, method="lower") for scores, share in building_scores)
    return float(np.floor(allowed / THRESHOLD_STEP) * THRESHOLD_STEP)


def drawn(count: int, total: int, rng) -> torch.Tensor:
    return torch.from_numpy(np.sort(rng.choice(total, size=min(count, total), replace=False)))


def train_presence(out, data, real_data, roof_checkpoint=None, seed: int = 0, progress=print) -> dict:
    """Train the presence head of ``roof_checkpoint`` (default the bundled network) as the module says; returns
    the figures written into the checkpoint's ``extra``."""
    from ..data.dataset import PreparedDataset
    from ..roof.reading import DIHEDRAL, averaged_reads
    from .roofnet import load_real_set

    out = Path(out)
    roofnet, payload = read_roofnet(roof_checkpoint)
    rng = np.random.default_rng(seed)
    train_split = PreparedDataset(data, "train")
    validation = PreparedDataset(data, "val")
    if not len(train_split) or not len(validation):
        raise EngineError(f"--data {data}: its training and validation splits must both hold buildings")
    real, held_out = load_real_set(real_data, VALIDATION_REAL, seed, user_crops=True)
    dataset_rows = drawn(DATASET_BUILDINGS, len(train_split), rng)
    dataset_images = torch.from_numpy(np.stack([train_split[int(i)]["image"] for i in dataset_rows])).permute(0, 3, 1, 2)
    positives = real["positive"][drawn(REAL_BUILDINGS, len(real["positive"]), rng)]
    images = torch.cat([dataset_images, real["image"][positives], real["image"][real["negative"]]])
    labels = torch.cat([torch.ones(len(dataset_images) + len(positives)), torch.zeros(len(real["negative"]))])
    progress(f"presence features of {len(images)} photos ({int(labels.sum())} with a building) under "
             f"{TRAINING_SYMMETRIES} symmetries each")
    images, labels = images.repeat(TRAINING_SYMMETRIES, 1, 1, 1), labels.repeat(TRAINING_SYMMETRIES)
    symmetries = [DIHEDRAL[int(i)] for i in rng.integers(len(DIHEDRAL), size=len(images))]
    features = features_of(roofnet, images, symmetries)
    head = fit_head(features, labels, roofnet.config.widths[-1], seed)
    network = RoofNet(replace(roofnet.config, presence_head=True))
    network.load_state_dict({**roofnet.state_dict(), **{f"presence.{k}": v for k, v in head.state_dict().items()}})
    network.eval()

    def scores(squares) -> np.ndarray:
        return np.concatenate([averaged_reads(network, squares[start:start + BATCH])[1]
                               for start in range(0, len(squares), BATCH)])

    progress("the operating point, on the validation split and the held-out sources")
    validation_scores = scores([validation[i]["image"] for i in range(len(validation))])
    held_out_squares = list(held_out["image"].permute(0, 2, 3, 1).numpy())
    held_out_buildings = scores([held_out_squares[i] for i in held_out["positive"]])
    held_out_empty = scores([held_out_squares[i] for i in held_out["negative"]])
    threshold = operating_point([(validation_scores, VALIDATION_REFUSALS), (held_out_buildings, HELD_OUT_REFUSALS)])
    network.config = replace(network.config, presence_threshold=threshold)
    figures = {"presence_threshold": threshold, "seed": seed,
               "validation_refused": float(np.mean(validation_scores < threshold)),
               "held_out_buildings_refused": float(np.mean(held_out_buildings < threshold)),
               "held_out_no_building_refused": float(np.mean(held_out_empty < threshold)),
               "training_photos": len(images) // TRAINING_SYMMETRIES}
    out.mkdir(parents=True, exist_ok=True)
    save_roofnet(out / "roofnet.pt", network, {**(payload.get("extra") or {}), "presence": figures})
    return figures
