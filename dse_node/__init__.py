"""Decentralized dynamic state estimation: one UKF per generator from its own PMU phasors.

The estimator knows only its own machine (``machine_models``) and its own terminal V, I phasors;
it never imports ``grid_sim_node``.  See docs/dse.md.
"""
from .bank import UKFBank
from .factory import make_bank, make_bank_for_contexts, make_estimator, make_estimator_for_context
from .process_models import MODELS, SixthOrderModel, ThirdOrderModel, make_model
from .tuning import DSETuning
from .ukf import LocalUKF, wrap_angle

__all__ = ["UKFBank", "make_bank", "make_bank_for_contexts", "make_estimator", "make_estimator_for_context", "MODELS", "SixthOrderModel", "ThirdOrderModel",
           "make_model", "DSETuning", "LocalUKF", "wrap_angle"]
