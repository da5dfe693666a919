"""A Zenoh router on 127.0.0.1 for tests: ``python -c ROUTER PORT`` prints "router up" once listening."""

ROUTER = """
import signal, sys, threading, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"router"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:%d"]' % int(sys.argv[1]))
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
with zenoh.open(conf):
    print("router up", flush=True)
    stop.wait()
"""
