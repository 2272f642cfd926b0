"""`--video`: an MP4 of a run, a chase view beside the car's own camera, behaviour and blend shown.

One video frame per camera frame (the camera's rate, 20 Hz by default): the chase view is rendered
by PyBullet's TinyRenderer from 0.7 m behind and 0.4 m above the car, looking at a point ahead of
it; the car camera frame is what the networks saw, scaled up without smoothing. Written with
OpenCV's `mp4v` codec (no extra dependency); frames go to the file as they come, so an interrupted
run keeps a playable video up to the last finished frame (OpenCV finalises on release).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

PANE_W, PANE_H = 320, 240
BAR_H = 44


class RunVideo:
    def __init__(self, path: str | Path, plant, fps: float):
        self.path = Path(path)
        self.plant = plant
        plant.texture_ground()  # the chase view is PyBullet's TinyRenderer
        size = (2 * PANE_W, PANE_H + BAR_H)
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not self._writer.isOpened():
            raise RuntimeError(f"{self.path}: OpenCV cannot write an mp4v video here")
        self.frames = 0
        self._aspect = PANE_W / PANE_H
        self._projection = p.computeProjectionMatrixFOV(60.0, self._aspect, 0.02, 30.0)

    def _chase(self) -> np.ndarray:
        pos, orn = p.getBasePositionAndOrientation(self.plant.body, physicsClientId=self.plant.client)
        yaw = p.getEulerFromQuaternion(orn)[2]
        fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        car = np.array(pos)
        eye = car - 0.7 * fwd + np.array([0.0, 0.0, 0.4])
        target = car + 0.4 * fwd
        view = p.computeViewMatrix(eye.tolist(), target.tolist(), [0, 0, 1], physicsClientId=self.plant.client)
        _, _, rgba, _, _ = p.getCameraImage(PANE_W, PANE_H, view, self._projection, renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=self.plant.client)
        return np.asarray(rgba, np.uint8).reshape(PANE_H, PANE_W, 4)[:, :, :3]

    def add(self, t: float, car_image: np.ndarray, text: str) -> None:
        chase = self._chase()
        car = cv2.resize(car_image, (PANE_W, PANE_H), interpolation=cv2.INTER_NEAREST)
        frame = np.full((PANE_H + BAR_H, 2 * PANE_W, 3), 30, np.uint8)
        frame[:PANE_H, :PANE_W] = chase
        frame[:PANE_H, PANE_W:] = car
        bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
        cv2.putText(bgr, f"t {t:6.2f} s  {text}", (8, PANE_H + 28), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                    (240, 240, 240), 1, cv2.LINE_AA)
        cv2.putText(bgr, "chase view", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
        cv2.putText(bgr, "car camera (network input)", (PANE_W + 8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (20, 20, 20), 1, cv2.LINE_AA)
        self._writer.write(bgr)
        self.frames += 1

    def close(self) -> None:
        self._writer.release()
