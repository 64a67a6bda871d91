"""Named exceptions of the package.

Every message names the file, scenario id or track id involved and states what was expected
versus what was found. The CLI turns any :class:`TeachersError` into a one-line error and a
non-zero exit code, without a traceback.
"""

from __future__ import annotations


class TeachersError(Exception):
    """Base class of every error this package raises on bad input or bad state."""


class InputFormatError(TeachersError):
    """An input file is malformed, truncated, or not of the expected format."""


class MissingColumnError(InputFormatError):
    """A tabular input lacks a required column."""


class InvalidValueError(InputFormatError):
    """An input holds a NaN, an infinite or an out-of-range value."""


class DuplicateIdError(InputFormatError):
    """An id (track, scenario, lane, row key) that must be unique occurs twice."""


class DanglingReferenceError(InputFormatError):
    """A reference (lane successor, neighbour, focal track) points at an id that does not exist."""


class TrackTooShortError(InputFormatError):
    """A track has fewer valid steps than a forecasting window needs."""


class EmptyInputError(InputFormatError):
    """An input directory or file holds nothing to convert."""


class UnsupportedVersionError(InputFormatError):
    """An input declares a format version this package cannot read."""


class ShardIntegrityError(InputFormatError):
    """A shard is not the file its set's manifest records, or not a regular file in the set.

    Other bytes or another size (a shard of another set swapped in, a truncated or altered
    file), a symbolic link that resolves outside the set's folder, or a FIFO, device or
    directory in a shard's place.
    """


class SchemaError(TeachersError):
    """A shard does not follow the documented Arrow schema (missing field, wrong type)."""


class SchemaVersionError(SchemaError):
    """A shard set was written with another schema version than this package reads."""


class OutputPathError(TeachersError):
    """An output path cannot be created or written (below a regular file, no permission)."""


class StaleShardsError(TeachersError):
    """An output directory holds shards made from other inputs or another configuration."""


class ConfigError(TeachersError):
    """A configuration has an unknown key, a wrong type or an out-of-range value."""


class WindowDurationError(ConfigError):
    """A window duration, seconds, is not a whole number of steps at the source's rate."""


class SimulationError(TeachersError):
    """The traffic simulator failed or produced unusable output."""


class CheckpointError(TeachersError):
    """A checkpoint is missing, truncated or belongs to another configuration."""


class PredictionShardError(TeachersError):
    """A prediction or teacher-target shard is inconsistent (NaN, missing member, duplicates)."""


class MetricInputError(TeachersError):
    """Inputs to a metric have inconsistent shapes or invalid probabilities."""


class LossInputError(TeachersError):
    """Inputs to a loss have inconsistent shapes, an unknown option or an out-of-range value."""


class ColumnTypeError(InputFormatError):
    """A column or field of an input has another data type than the format prescribes."""


class UnknownNetworkError(ConfigError):
    """A simulator network name is neither a generated network nor a shipped OSM network."""


class MissingElementError(InputFormatError):
    """A structured input (XML, JSON) lacks a required element, attribute or child."""


class MissingInputError(InputFormatError):
    """A file or directory a stage needs (a run's metrics.csv, an eval's metrics.json) is absent."""


class RecordFormatError(InputFormatError):
    """A framed binary record (TFRecord) is truncated or fails its length or data checksum."""


class ProtoDecodeError(InputFormatError):
    """A record's bytes are not a valid protocol buffer of the expected message."""


class UnknownScenarioError(DanglingReferenceError):
    """A prediction or target names a scenario id that the scenario shards do not hold."""


class HorizonMismatchError(InputFormatError):
    """A trajectory has another number of future steps T than the reader or scenario expects."""


class ProbabilitySumError(InvalidValueError):
    """A scenario's mode probabilities (or target confidences) do not sum to 1."""


class NoFutureError(InputFormatError):
    """A stage that needs ground truth got a scenario without a future (the AV2 test split)."""


class PipelineRecordError(InputFormatError):
    """A pipeline's stage record (``WORKDIR/.pipeline/<stage>.json``) is not one it wrote."""
