"""The live view's server listens where it is told: loopback by default."""

import socket
from urllib.parse import urlparse

from diagrams.cli import _live_meshcat


def _listening_addresses(port: int) -> set[str]:
    """The local IPv4 and IPv6 addresses on which some socket of this
    machine listens on TCP `port` (from /proc/net/tcp{,6}: state 0A)."""
    found = set()
    for table, family in (
        ("/proc/net/tcp", socket.AF_INET),
        ("/proc/net/tcp6", socket.AF_INET6),
    ):
        try:
            lines = open(table).read().splitlines()[1:]
        except FileNotFoundError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, local_port = local.split(":")
            if state != "0A" or int(local_port, 16) != port:
                continue
            raw = bytes.fromhex(address)
            # /proc writes each 32-bit word in host (little-endian) order.
            raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
            found.add(socket.inet_ntop(family, raw))
    return found


def _port(meshcat) -> int:
    return urlparse(meshcat.web_url()).port


def test_the_live_view_listens_on_loopback_only(capsys):
    meshcat = _live_meshcat(None)
    assert _listening_addresses(_port(meshcat)) == {"127.0.0.1"}
    err = capsys.readouterr().err
    assert "live view: http://127.0.0.1:" in err
    assert "warning" not in err


def test_meshcat_host_opens_it_wider_with_a_warning(capsys):
    meshcat = _live_meshcat("0.0.0.0")
    assert "0.0.0.0" in _listening_addresses(_port(meshcat))
    assert "warning: the live view listens on 0.0.0.0" in capsys.readouterr().err


def test_meshcat_host_needs_meshcat(tmp_path, capsys):
    from diagrams.cli import main

    out = tmp_path / "o"
    assert main(["simulate", "lab", "--out", str(out), "--meshcat-host", "*"]) == 2
    assert "--meshcat-host goes with --meshcat" in capsys.readouterr().err
    assert not out.exists()
