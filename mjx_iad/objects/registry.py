"""Category name -> seeded generator. The split follows UMPNet / the paper (11 train + 10 test)."""

from __future__ import annotations

from collections.abc import Callable

from mjx_iad.objects.appliances import dishwasher, microwave, oven, refrigerator, safe, washing_machine
from mjx_iad.objects.builder import ObjectBuilder
from mjx_iad.objects.containers import box, bucket, kettle, kitchen_pot, toilet, trash_can
from mjx_iad.objects.devices import laptop, phone, stapler, switch
from mjx_iad.objects.furniture import folding_chair, table
from mjx_iad.objects.openings import door_object, window
from mjx_iad.objects.storage import storage_furniture

TRAIN_CATEGORIES = (
    "StorageFurniture",
    "Window",
    "TrashCan",
    "Laptop",
    "Refrigerator",
    "Toilet",
    "Kettle",
    "Stapler",
    "FoldingChair",
    "Switch",
    "Microwave",
)
TEST_CATEGORIES = (
    "Table",
    "Dishwasher",
    "Safe",
    "Door",
    "KitchenPot",
    "Oven",
    "WashingMachine",
    "Box",
    "Bucket",
    "Phone",
)

GENERATORS: dict[str, Callable[[int], ObjectBuilder]] = {
    "StorageFurniture": storage_furniture,
    "Laptop": laptop,
    "Phone": phone,
    "Switch": switch,
    "Stapler": stapler,
    "TrashCan": trash_can,
    "Kettle": kettle,
    "KitchenPot": kitchen_pot,
    "Box": box,
    "Bucket": bucket,
    "Toilet": toilet,
    "Refrigerator": refrigerator,
    "Microwave": microwave,
    "Dishwasher": dishwasher,
    "Oven": oven,
    "WashingMachine": washing_machine,
    "Safe": safe,
    "Window": window,
    "Door": door_object,
    "Table": table,
    "FoldingChair": folding_chair,
}


def generate(category: str, seed: int) -> ObjectBuilder:
    try:
        gen = GENERATORS[category]
    except KeyError:
        known = ", ".join(sorted(GENERATORS))
        raise KeyError(f"unknown category '{category}'; known: {known}") from None
    return gen(seed)
