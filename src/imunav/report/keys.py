"""The report's figure names, in a module that imports nothing: the command that writes the
report needs them in its own process (to remove an earlier run's figures), where the
figures' code and matplotlib are never imported (they are drawn in the renderer,
:mod:`imunav.report.renderer`)."""

from __future__ import annotations

__all__ = ["FIGURE_KEYS", "FUSION_FIGURES"]

FIGURE_KEYS = (
    "fig0_mag_xy", "fig1_mag_yaw", "fig2_gyro_yaw", "fig3_cf_panels", "fig4_velocity_imu",
    "fig5_velocity_gps", "fig6_trajectory", "fig7_dynamics", "fig8_heading_error",
    "fig9_error_growth", "fig10_truth_errors", "fig11_fusion",
)
"""File stems of the figures (``fig10_truth_errors`` only for simulated runs)."""

FUSION_FIGURES = ("fig11_fusion",)
"""The figures that show the fusion's result; the others read nothing of it (a command
has them drawn while its fusion still runs: :func:`imunav.report.document.draw_figures`)."""
