"""Task definitions: the training tasks' markers (the paper's lookup table WP), fiducials and geometry.

A task is a YAML file that both the twin (rendering, scripted expert, collisions) and the pipeline
(registration, API correction, metrics) read. See ``docs``/README for the schema and
:func:`load_task` for validation.
"""

from dvstear.tasks.definition import (
    BUILTIN_TASKS,
    Marker,
    PickAndPlace,
    Post,
    Primitive,
    TaskDefinition,
    TaskError,
    WireChaser,
    load_task,
    task_from_dict,
)

__all__ = [
    "BUILTIN_TASKS",
    "Marker",
    "PickAndPlace",
    "Post",
    "Primitive",
    "TaskDefinition",
    "TaskError",
    "WireChaser",
    "load_task",
    "task_from_dict",
]
