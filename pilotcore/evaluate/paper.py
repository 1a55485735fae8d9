"""The paper's published numbers (``shared/reference/paper-method.md``), for the tables printed beside ours.

MSE in rad^2/s^2 at the reference trim 750 ft/s / 15,000 ft; per maneuver, per row, the P, Q, R and PQR values.
"""

from __future__ import annotations

CDAGGER: dict[str, dict[str, dict[str, float]]] = {
    "split_s": {
        "bc": {"p_mse": 0.2402, "q_mse": 0.1555, "r_mse": 0.0663, "pqr_mse": 0.1540},
        "it1": {"p_mse": 0.0334, "q_mse": 0.0119, "r_mse": 0.00041, "pqr_mse": 0.0152},
        "it2": {"p_mse": 0.0252, "q_mse": 0.0072, "r_mse": 0.000076, "pqr_mse": 0.0111},
    },
    "chandelle": {
        "bc": {"p_mse": 0.04008, "q_mse": 0.00193, "r_mse": 0.00367, "pqr_mse": 0.015},
        "it1": {"p_mse": 0.05479, "q_mse": 0.00336, "r_mse": 0.00088, "pqr_mse": 0.019679},
        "it2": {"p_mse": 0.01364, "q_mse": 0.00083, "r_mse": 0.00027, "pqr_mse": 0.00491},
    },
}

TRANSFER: dict[str, dict[str, float]] = {
    "split_s": {"p_mse": 0.0125, "q_mse": 0.0030, "r_mse": 7.5693e-5, "pqr_mse": 0.0052},
    "chandelle": {"p_mse": 0.0481, "q_mse": 0.0174, "r_mse": 0.0021, "pqr_mse": 0.0226},
}

TRANSFER_PARAMETERS = {"total": 1_080_214, "trainable": 103_812, "frozen": 976_402}
