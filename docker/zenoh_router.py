"""A Zenoh router in the project's own image: open a session in ``router`` mode and wait.

    python /opt/shearloop/zenoh_router.py /etc/shearloop/router.json5

The config file (docker/zenoh/router.json5) sets the mode, the listen endpoint, user/password
authentication and the access control list. Stops cleanly on SIGTERM/SIGINT.
"""

import signal
import sys
import threading

import zenoh


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: zenoh_router.py CONFIG.json5", file=sys.stderr)
        return 2
    conf = zenoh.Config.from_file(argv[1])
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = zenoh.open(conf)
    print(f"zenoh router {session.zid()} up ({argv[1]})", flush=True)
    stop.wait()
    session.close()
    print("zenoh router stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
