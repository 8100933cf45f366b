"""Few-shot traffic-sign detector: CNN features + random forest as one fully convolutional network.

Heavy imports (torch) happen here only when the detect stage is used, not at ``import geosigns``.
"""

from geosigns.detect.detector import detect_images
from geosigns.detect.model import DetectorModel, load_model, save_model

__all__ = ["DetectorModel", "detect_images", "load_model", "save_model"]
