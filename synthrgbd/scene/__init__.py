"""Scenes: the model, the JSON format, parametric furniture, procedural rooms, cuboid-ification."""

from .errors import SceneError
from .io import FORMAT, load_scene, save_scene, scene_from_dict, scene_to_dict
from .model import Cuboid, MeshShape, Room, Scene, SceneObject, yaw_matrix

__all__ = [
    "FORMAT", "Cuboid", "MeshShape", "Room", "Scene", "SceneError", "SceneObject", "load_scene",
    "save_scene", "scene_from_dict", "scene_to_dict", "yaw_matrix",
]
