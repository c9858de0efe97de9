"""``piezod serve`` (alias ``piezod daemon``): the daemon and its REST API, in the foreground."""

from __future__ import annotations

import argparse
from pathlib import Path


def command_serve(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from piezod.daemon.config import find_config, load_config
    from piezod.daemon.serve import serve

    level = "DEBUG" if args.debug else args.log_level.upper()
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    config = load_config(find_config(args.config))
    asyncio.run(serve(config, host=args.host, port=args.port, state_dir=args.state_dir, debug=args.debug))
    return 0


def register(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    serve = commands.add_parser(
        "serve",
        aliases=["daemon"],
        help="run the daemon and its REST API",
        description="Run piezod's daemon: connect to the configured robots, recover the jobs a previous run "
        "left, run queued jobs one at a time per robot, and serve the REST API (docs at /docs). "
        "Configuration: --config, else $PIEZOD_CONFIG, else /etc/piezod/piezod.toml, else one emulated robot. "
        "Stops cleanly on Ctrl-C or SIGTERM, stopping the robots first.",
    )
    serve.add_argument("--config", type=Path, help="configuration file (TOML)")
    serve.add_argument("--host", help="address to listen on (default 127.0.0.1; anything else needs an API key)")
    serve.add_argument("--port", type=int, help="port to listen on (default 8780)")
    serve.add_argument("--state-dir", type=Path, help="where the job database lives (overrides the config)")
    serve.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    serve.add_argument(
        "--debug", action="store_true", help="log at debug level, with the whole stack of each stall of the event loop"
    )
    serve.set_defaults(handler=command_serve)
