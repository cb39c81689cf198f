"""The constant-velocity start of fine-only tracking stays on SE(3) (no geometric blow-up of rounding)."""
import math

import torch

from dgslam.geometry.se3 import se3_exp
from dgslam.slam.coarse import ConstantVelocity


def test_constant_velocity_stays_rigid_with_float32_inputs():
    cv = ConstantVelocity()
    step = se3_exp(torch.tensor([0.01, -0.005, 0.02, 0.002, 0.003, -0.001], dtype=torch.float64))
    pose = torch.eye(4, dtype=torch.float64)
    for _ in range(200):
        pred = cv.predict()
        # what a float32 refinement hands back: the prediction moved a little, rounded to float32
        pose = (step @ pred).to(torch.float32).to(torch.float64) if cv.last is not None else step
        cv.update(pose)
    P = cv.predict()
    R = P[:3, :3]
    assert torch.allclose(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-9)
    assert math.isfinite(float(P.abs().max())) and float(P[:3, 3].norm()) < 100.0
