"""The sweep spec: a TOML file, parsed and validated before anything runs.

:func:`load_spec` reads a file, :func:`parse_spec` a mapping (the parsed TOML);
both return a frozen :class:`SweepSpec` or raise :class:`SpecError`, whose
message names the offending key and its value (the CLI prints it as one line and
exits with status 2). Every key is documented in :data:`KEYS` (the README's
table is this table).

Modules: :mod:`.keys` (the table of keys, the defaults), :mod:`.types` (:class:`SweepSpec`, :class:`Vehicle`),
:mod:`.parse` (:func:`load_spec`, :func:`parse_spec`), and one per concept of the keys: :mod:`.grid` (seeds,
profiles, vary, the grid's size), :mod:`.plant` (tyre, friction, input noise and delay, offsets),
:mod:`.vehicles`, :mod:`.estimation` (known, init and the prior, estimator options); :mod:`.values` holds
:class:`SpecError` and the checks of one value.
"""

from .estimation import option_kwargs
from .keys import DEFAULT_BATCH_SIZE, DEFAULT_TRACE_DT, KEYS, MAX_BATCH_SIZE, SIM_AXES, VARY_AXES
from .parse import load_spec, parse_spec
from .types import SweepSpec, Vehicle, considered, input_noise_text
from .values import SpecError

__all__ = ["SpecError", "SweepSpec", "Vehicle", "load_spec", "parse_spec", "KEYS", "VARY_AXES",
           "SIM_AXES", "DEFAULT_BATCH_SIZE", "DEFAULT_TRACE_DT", "MAX_BATCH_SIZE", "considered",
           "input_noise_text", "option_kwargs"]
