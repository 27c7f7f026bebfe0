"""Waymo Open Motion `MotionChallengeSubmission` protobuf classes, built at runtime without protoc or TensorFlow.

The descriptor mirrors waymo-research/waymo-open-dataset @ 99a4cb3f,
``src/waymo_open_dataset/protos/motion_submission.proto`` (proto2, package ``waymo.open_dataset``), field
numbers, types and packing as there: ``Trajectory.center_x`` = 2 and ``center_y`` = 3 (packed float),
``ScoredTrajectory`` {trajectory = 1, confidence = 2 float}, ``SingleObjectPrediction`` {object_id = 1 int32,
trajectories = 2}, ``PredictionSet`` {predictions = 1}, ``ChallengeScenarioPredictions`` {scenario_id = 1,
oneof prediction_set: single_predictions = 2 (joint_prediction = 3 is not declared: this pipeline predicts
single objects)}, ``MotionChallengeSubmission`` {scenario_predictions = 1, submission_type = 2 (enum,
declared int32: MOTION_PREDICTION = 1), account_name = 3, unique_method_name = 4, authors = 5,
affiliation = 6, description = 7, method_link = 8, uses_lidar_data = 9, uses_camera_data = 10,
uses_public_model_pretraining = 11, num_model_parameters = 12 (string), public_model_names = 13}.
Built the way `dtnt_pipeline.raw.waymo_proto` builds the Scenario classes, in a private descriptor pool.
"""

from __future__ import annotations

from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

PACKAGE = "waymo.open_dataset"
FILE_NAME = "dtnt_pipeline/waymo_motion_submission_subset.proto"
MOTION_PREDICTION = 1  # MotionChallengeSubmission.SubmissionType

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {"float": _F.TYPE_FLOAT, "int32": _F.TYPE_INT32, "bool": _F.TYPE_BOOL, "string": _F.TYPE_STRING}
# message -> {field name: (number, type or message, repeated, packed, oneof index)}
_MESSAGES: dict[str, dict[str, tuple[int, str, bool, bool, int | None]]] = {
    "Trajectory": {"center_x": (2, "float", True, True, None), "center_y": (3, "float", True, True, None)},
    "ScoredTrajectory": {
        "trajectory": (1, "Trajectory", False, False, None),
        "confidence": (2, "float", False, False, None),
    },
    "SingleObjectPrediction": {
        "object_id": (1, "int32", False, False, None),
        "trajectories": (2, "ScoredTrajectory", True, False, None),
    },
    "PredictionSet": {"predictions": (1, "SingleObjectPrediction", True, False, None)},
    "ChallengeScenarioPredictions": {
        "scenario_id": (1, "string", False, False, None),
        "single_predictions": (2, "PredictionSet", False, False, 0),
    },
    "MotionChallengeSubmission": {
        "scenario_predictions": (1, "ChallengeScenarioPredictions", True, False, None),
        "submission_type": (2, "int32", False, False, None),
        "account_name": (3, "string", False, False, None),
        "unique_method_name": (4, "string", False, False, None),
        "authors": (5, "string", True, False, None),
        "affiliation": (6, "string", False, False, None),
        "description": (7, "string", False, False, None),
        "method_link": (8, "string", False, False, None),
        "uses_lidar_data": (9, "bool", False, False, None),
        "uses_camera_data": (10, "bool", False, False, None),
        "uses_public_model_pretraining": (11, "bool", False, False, None),
        "num_model_parameters": (12, "string", False, False, None),
        "public_model_names": (13, "string", True, False, None),
    },
}
_ONEOFS = {"ChallengeScenarioPredictions": ["prediction_set"]}


def build_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The FileDescriptorProto (proto2) of the submission messages."""
    file_proto = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto2")
    for message_name, fields in _MESSAGES.items():
        message = file_proto.message_type.add(name=message_name)
        for name, (number, kind, repeated, packed, oneof) in fields.items():
            label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
            field = message.field.add(name=name, number=number, label=label)
            if kind in _SCALARS:
                field.type = _SCALARS[kind]
            else:
                field.type, field.type_name = _F.TYPE_MESSAGE, f".{PACKAGE}.{kind}"
            if packed:
                field.options.packed = True
            if oneof is not None:
                field.oneof_index = oneof
        for oneof_name in _ONEOFS.get(message_name, []):
            message.oneof_decl.add(name=oneof_name)
    return file_proto


def _build_classes() -> dict[str, type[Message]]:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(build_file_descriptor())
    return {n: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{n}")) for n in _MESSAGES}


CLASSES: dict[str, type[Message]] = _build_classes()
MotionChallengeSubmission: Any = CLASSES["MotionChallengeSubmission"]
ChallengeScenarioPredictions: Any = CLASSES["ChallengeScenarioPredictions"]
