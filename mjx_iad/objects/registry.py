"""Category name -> seeded generator. The split follows UMPNet / the paper (11 train + 10 test)."""

from __future__ import annotations

from collections.abc import Callable

from mjx_iad.objects.builder import ObjectBuilder
from mjx_iad.objects.devices import laptop, phone, stapler, switch
from mjx_iad.objects.storage import storage_furniture

TRAIN_CATEGORIES = ("StorageFurniture", "Window", "TrashCan", "Laptop", "Refrigerator", "Toilet", "Kettle",
                    "Stapler", "FoldingChair", "Switch", "Microwave")
TEST_CATEGORIES = ("Table", "Dishwasher", "Safe", "Door", "KitchenPot", "Oven", "WashingMachine", "Box", "Bucket",
                   "Phone")

GENERATORS: dict[str, Callable[[int], ObjectBuilder]] = {
    "StorageFurniture": storage_furniture,
    "Laptop": laptop,
    "Phone": phone,
    "Switch": switch,
    "Stapler": stapler,
}


def generate(category: str, seed: int) -> ObjectBuilder:
    try:
        gen = GENERATORS[category]
    except KeyError:
        known = ", ".join(sorted(GENERATORS))
        raise KeyError(f"unknown category '{category}'; known: {known}") from None
    return gen(seed)
