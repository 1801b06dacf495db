"""``apest dbc``: the DBC of the frames apest publishes, from the installed package.

An installed apest has no checkout's ``dbc/`` folder, yet whoever reads its frames
needs their layout. This prints (or writes, with ``--out``) the ``APEST_Estimate*``
and ``APEST_Status`` messages of the packaged ``dbc/apest.dbc`` at the ids the
configuration gives them (``can.output_priority``, ``can.output_source_address``;
docs/interface.md), one per configured wheel. When the configuration reads the
built-in input layout (no ``can.dbc``), its input messages are in the file too, so
``candump can0 | python -m cantools decode apest.dbc`` decodes the whole bus.

``--out FILE`` is written atomically (a temporary file in the same folder, then
renamed) and never over one of the command's inputs: the configuration file or a DBC
it names.

Exit codes: 0 written; 2 a bad configuration, an ``--out`` in a folder that does not
exist, an ``--out`` that is a folder or one of the inputs.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from apest.cli.options import add_config
from apest.cli.usage import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "dbc",
        help="print or write the DBC of the frames apest publishes (to decode them)",
        description=(
            "Print the DBC of apest's own frames (APEST_Estimate per wheel, APEST_Status) "
            "from the installed package, at the ids the configuration gives them; with "
            "the built-in input layout its input messages too. Decode a capture with it: "
            "candump -L can0 | python -m cantools decode apest.dbc"
        ),
        epilog="The layout and its signals: docs/interface.md.",
    )
    add_config(p)
    p.add_argument(
        "--out",
        metavar="FILE",
        help="write the DBC here (atomically; never over the configuration or its DBCs) "
        "instead of printing it",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from apest.config import ConfigError, load_config

    try:
        config = load_config(args.config)
        text = output_dbc(config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if args.out is None:
        try:
            sys.stdout.write(text)
            sys.stdout.flush()
        except BrokenPipeError:  # `apest dbc | head`: the reader had enough
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    from apest.io.atomic import AtomicOutput, Output, check_outputs

    check_outputs(
        [Output("--out", args.out, (".dbc",), "apest writes a DBC here", stdout=True)],
        [("an input", p) for p in inputs(config, args.config)],
    )
    with AtomicOutput(args.out) as fh:
        fh.write(text)
    return 0


def output_dbc(config: Any) -> str:
    """The DBC text of what apest publishes under ``config``.

    >>> import cantools
    >>> from apest.config import parse_config
    >>> db = cantools.database.load_string(output_dbc(parse_config("")))
    >>> hex(db.get_message_by_name("APEST_EstimateFL").frame_id)
    '0x18ff2080'
    >>> cfg = parse_config("[can]\\noutput_source_address = 0x81\\n")
    >>> db = cantools.database.load_string(output_dbc(cfg))
    >>> hex(db.get_message_by_name("APEST_Status").frame_id)
    '0x18ff2f81'
    """
    import cantools

    from apest.config import BUILTIN_DBC
    from apest.io.codec import OutputEncoder

    wheels = [w.name for w in config.estimator.wheels]
    encoder = OutputEncoder(config, wheels)
    ids = {f"APEST_Estimate{w}": spec[0] for w, spec in encoder.estimates.items()}
    ids["APEST_Status"] = encoder.status[0]
    # a fresh load: the codec's cached database must not see the ids changed
    db = cantools.database.can.Database()
    db.add_dbc_file(str(BUILTIN_DBC))
    builtin_inputs = not config.can.dbc
    messages = []
    for msg in db.messages:
        if msg.name in ids:
            msg.frame_id = ids[msg.name]
            messages.append(msg)
        elif builtin_inputs and not msg.name.startswith("APEST_"):
            messages.append(msg)
    sa = config.can.output_source_address
    for node in db.nodes:
        if node.name == "APEST":
            node.comment = f"apest application-pressure estimator, source address 0x{sa:02X}"
    try:
        out = cantools.database.can.Database(
            messages=messages,
            nodes=db.nodes,
            buses=db.buses,
            version=db.version,
            dbc_specifics=db.dbc,
            strict=True,
        )
    except cantools.database.errors.Error as exc:
        raise UsageError(f"the configured output ids do not make a DBC: {exc}") from None
    text: str = out.as_dbc_string()
    return text


def inputs(config: Any, config_path: str | None) -> list[Path]:
    """The files this command reads: the configuration and the DBCs it names."""
    from apest.config import BUILTIN_DBC

    found = [BUILTIN_DBC, *config.dbc_paths()]
    if config_path is not None:
        found.append(Path(config_path))
    return found
