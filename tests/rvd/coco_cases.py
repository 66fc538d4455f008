"""COCO truth and results built by hand, for the AP and evaluation tests."""

from __future__ import annotations

W, H = 100, 100  # image area 10000 px^2: small < 25 px^2, medium < 250 px^2, large >= 250 px^2

LARGE = [10, 10, 40, 20]   # 800 px^2 = 8 %
MEDIUM = [60, 60, 10, 10]  # 100 px^2 = 1 %
SMALL = [80, 10, 4, 4]     # 16 px^2 = 0.16 %


def coco_truth(boxes_by_image, cats=None):
    """COCO truth; ``boxes_by_image`` {image_id: [[x, y, w, h], ...]}, all category 1 unless ``cats``."""
    images = [{"id": i, "width": W, "height": H} for i in sorted(boxes_by_image)]
    anns = []
    for i in sorted(boxes_by_image):
        for b in boxes_by_image[i]:
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": 1, "bbox": list(b)})
    if cats:
        for a, c in zip(anns, cats, strict=True):
            a["category_id"] = c
    return {"images": images, "annotations": anns,
            "categories": [{"id": 1, "name": "vehicle"}, {"id": 2, "name": "pedestrian_cyclist"}]}


def coco_det(image_id, bbox, score, cat=1):
    """One COCO result."""
    return {"image_id": image_id, "category_id": cat, "bbox": list(bbox), "score": score}
