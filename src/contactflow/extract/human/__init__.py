"""Contact flow from human demonstrations (paper Sec 3.3.1).

``mano`` (hand model), ``fit`` (MANO to lifted keypoints), ``contact`` (gating, smoothing,
contact points), ``motion`` (object motion without a pose track), ``render`` (hand/object
masks), ``qc`` (detector box check), ``pipeline`` (``extract_human_episode``). MANO / TACO /
OakInk2 pickles are read by the restricted unpickler ``contactflow.data.safe_pickle``. See docs/human.md.
"""

from contactflow.extract.human.contact import ContactConfig, frame_contact_test, smooth_binary
from contactflow.extract.human.fit import FitConfig, fit_mano_to_keypoints, lift_keypoints
from contactflow.extract.human.mano import ManoLayer, ManoModel, load_mano, synthetic_mano_model
from contactflow.extract.human.pipeline import HumanExtractionConfig, HumanExtractionResult, extract_human_episode

__all__ = ["ContactConfig", "FitConfig", "HumanExtractionConfig", "HumanExtractionResult", "ManoLayer", "ManoModel",
           "extract_human_episode", "fit_mano_to_keypoints", "frame_contact_test", "lift_keypoints", "load_mano",
           "smooth_binary", "synthetic_mano_model"]
