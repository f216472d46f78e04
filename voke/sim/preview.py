"""A picture of one simulated frame pair with its ground truth drawn over it."""

from __future__ import annotations

import cv2
import numpy as np

from voke.geometry import project_world_points
from voke.sim.rig import SimFrame, SimRig

KEYPOINT_RGB = (255, 60, 60)
#: corner colours in detector order: (-h,-h), (+h,-h), (+h,+h), (-h,+h)
CORNER_RGB = ((255, 0, 0), (0, 200, 0), (0, 90, 255), (255, 220, 0))


def annotate_frame(sim: SimRig, frame: SimFrame) -> np.ndarray:
    """Both cameras side by side (H, W * n, 3) RGB, with ground-truth key points and tag corners.

    The projected ground-truth key points are red discs, labelled; tag corners have one colour per
    corner index, tag id at the centre.
    """
    panels = []
    for cam in sim.camera_names:
        img = frame.images[cam].copy()
        uv = project_world_points(frame.keypoints, frame.T_base_cam[cam], sim.intrinsics[cam])
        for name, (u, v) in zip(sim.robot.keypoint_names, uv):
            cv2.circle(img, (round(u), round(v)), 5, KEYPOINT_RGB, -1, cv2.LINE_AA)
            cv2.putText(
                img,
                name,
                (round(u) + 7, round(v)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                KEYPOINT_RGB,
                1,
                cv2.LINE_AA,
            )
        for tag_id, corners in frame.tag_corners_px[cam].items():
            for (u, v), color in zip(corners, CORNER_RGB):
                cv2.circle(img, (round(u), round(v)), 2, color, -1, cv2.LINE_AA)
            cu, cv_ = corners.mean(axis=0)
            cv2.putText(
                img,
                str(tag_id),
                (round(cu) - 4, round(cv_) + 4),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (0, 200, 255),
                1,
                cv2.LINE_AA,
            )
        cv2.putText(
            img,
            f"{cam}  t={frame.time_s:.2f} s",
            (8, 20),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.55,
            (220, 220, 220),
            1,
            cv2.LINE_AA,
        )
        panels.append(img)
    return np.hstack(panels)
