"""Protocols for learned models, their built-in (oracle / classical) implementations, and the
adapters that load the real models from local weights."""

from contactflow.backends.geometric import (
    CroppedCloudSegmenter2D,
    GeometricInteractionFilter,
    SupportPlaneDetector3D,
)
from contactflow.backends.nouns import BuiltinNounMatcher, SpacyNounExtractor, noun_extractor
from contactflow.backends.oracle import (
    OracleDetector3D,
    OracleMaskDetector3D,
    OraclePoseDetector3D,
    OracleSegmenter2D,
)
from contactflow.backends.protocols import (
    Box3D,
    Detector3D,
    FilterDecision,
    FrameObservation,
    InteractionFilter,
    InteractionSample,
    NounExtractor,
    ObjectPoseOracle,
    Segmenter2D,
)

__all__ = [
    "Box3D", "BuiltinNounMatcher", "CroppedCloudSegmenter2D", "Detector3D", "FilterDecision", "FrameObservation",
    "GeometricInteractionFilter", "InteractionFilter", "InteractionSample", "NounExtractor", "ObjectPoseOracle",
    "OracleDetector3D", "OracleMaskDetector3D", "OraclePoseDetector3D", "OracleSegmenter2D", "Segmenter2D",
    "SpacyNounExtractor", "SupportPlaneDetector3D", "noun_extractor",
]
