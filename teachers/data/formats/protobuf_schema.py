"""Protocol-buffer schemas built at run time from tables (no protoc, no generated code).

A schema is written as tables, message -> ``(name, number, "[repeated|packed] type"[, oneof])``
field specs and ``"<Message>.<Enum>"`` -> ``(name, number)`` values, in the layout of the
Waymo Open Motion Scenario tables (:mod:`teachers.data.sources.womd.proto`) and of its
challenge submission (:mod:`teachers.data.formats.womd_submission`); this module turns such
tables into a ``FileDescriptorProto`` and its message classes, in a private pool.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

#: The package of every Waymo Open Dataset message.
WAYMO_PACKAGE = "waymo.open_dataset"

_FD = descriptor_pb2.FieldDescriptorProto
_SCALARS: dict[str, int] = {
    "double": _FD.TYPE_DOUBLE, "float": _FD.TYPE_FLOAT, "int32": _FD.TYPE_INT32,
    "int64": _FD.TYPE_INT64, "bool": _FD.TYPE_BOOL, "string": _FD.TYPE_STRING,
    "bytes": _FD.TYPE_BYTES,
}


def _add_field(message: descriptor_pb2.DescriptorProto, spec: tuple[Any, ...],
               oneofs: list[str], package: str, enums: Mapping[str, Any]) -> None:
    name, number, kind = spec[:3]
    label, _, type_name = kind.rpartition(" ")
    field = message.field.add(name=name, number=number)
    field.label = _FD.LABEL_REPEATED if label in ("repeated", "packed") else _FD.LABEL_OPTIONAL
    if label == "packed":
        field.options.packed = True
    if type_name in _SCALARS:
        field.type = _SCALARS[type_name]
    else:
        field.type = _FD.TYPE_ENUM if type_name in enums else _FD.TYPE_MESSAGE
        field.type_name = f".{package}.{type_name}"
    if len(spec) > 3:
        if spec[3] not in oneofs:
            oneofs.append(spec[3])
            message.oneof_decl.add(name=spec[3])
        field.oneof_index = oneofs.index(spec[3])


def build_file_descriptor(file_name: str, package: str,
                          messages: Mapping[str, list[tuple[Any, ...]]],
                          enums: Mapping[str, list[tuple[str, int]]]
                          ) -> descriptor_pb2.FileDescriptorProto:
    """Schema tables (message -> field specs, enum -> values) as a proto2 file.

    Args:
        file_name: The file's name in its pool (one not used by any official file).
        package: The proto package, e.g. ``waymo.open_dataset``.
        messages: Message -> field specs, as :data:`teachers.data.sources.womd.proto.MESSAGES`.
        enums: ``"<Message>.<Enum>"`` -> values, as :data:`teachers.data.sources.womd.proto.ENUMS`.

    Returns:
        The ``FileDescriptorProto``.
    """
    proto = descriptor_pb2.FileDescriptorProto(name=file_name, package=package, syntax="proto2")
    built = {}
    for name, specs in messages.items():
        message = proto.message_type.add(name=name)
        built[name] = message
        oneofs: list[str] = []
        for spec in specs:
            _add_field(message, spec, oneofs, package, enums)
    for full_name, values in enums.items():
        owner, _, enum_name = full_name.partition(".")
        enum = built[owner].enum_type.add(name=enum_name)
        for value_name, number in values:
            enum.value.add(name=value_name, number=number)
    return proto


def build_message_classes(proto: descriptor_pb2.FileDescriptorProto) -> dict[str, Any]:
    """Message name -> class of every top-level message of ``proto``, in a private pool."""
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    # GetMessageClass since protobuf 4.22; MessageFactory.GetPrototype before (3.20.2 here).
    get_class = getattr(message_factory, "GetMessageClass", None)
    if get_class is None:
        get_class = message_factory.MessageFactory(pool).GetPrototype
    return {message.name: get_class(pool.FindMessageTypeByName(f"{proto.package}."
                                                               f"{message.name}"))
            for message in proto.message_type}
