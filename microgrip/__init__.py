"""microgrip: online estimation of a pinched sample's damping c and stiffness k.

The model is the two-jaw MEMS micro-gripper of Di Giamberardino et al.; see the README.
"""

from .params import PAPER_CASES, GripperParams, ParameterError, Tissue, TissueSchedule, load_toml, paper_case
from .tissue import HuntCrossley, KelvinVoigt, TissueModel, Zener, tissue_model

__all__ = ["GripperParams", "Tissue", "TissueSchedule", "PAPER_CASES", "paper_case", "load_toml",
           "ParameterError", "TissueModel", "KelvinVoigt", "HuntCrossley", "Zener", "tissue_model"]
__version__ = "0.1.0"
