"""The views wing: figures of a diagnosis, the MeshCat replay, text reports of a robot.

matplotlib and meshcat are imported when something is drawn, not before.
"""

from .plots import plot_diagnosis
from .report import info_text
from .viz import Replay, Viewer, replay_of, save_html, static_html

__all__ = ["Replay", "Viewer", "info_text", "plot_diagnosis", "replay_of", "save_html", "static_html"]
