"""A local `d3human batch` keeps Ray on loopback; a manifest line must name a folder."""

import ipaddress
import threading

import pytest

from d3human_addon.cli import main as cli_main
from d3human_addon.core.batch.manifest import read_manifest
from d3human_addon.core.errors import InputError


@pytest.mark.parametrize("line", ["/", "/..", "../" * 40])
def test_manifest_line_naming_the_root_is_refused(tmp_path, line):
    manifest = tmp_path / "manifest.txt"
    manifest.write_text(f"anna\n{line}\n")
    with pytest.raises(InputError) as info:
        read_manifest(manifest)
    message = str(info.value)
    assert f"{manifest}, line 2" in message
    assert "filesystem root" in message and "no folder name" in message


def _is_loopback(ip: str) -> bool:
    address = ipaddress.ip_address(ip.split("%")[0])
    mapped = getattr(address, "ipv4_mapped", None)
    return (mapped or address).is_loopback


class SocketWatcher(threading.Thread):
    """Lists, every 0.1 s, the listening TCP and bound UDP sockets of this process and all
    its descendants (Ray's GCS, raylet, agents and workers) until stopped."""

    def __init__(self, psutil):
        super().__init__(daemon=True)
        self.psutil = psutil
        self.seen: dict[tuple, str] = {}  # (pid, ip, port, kind) -> process command
        self.done = threading.Event()

    def run(self):
        while not self.done.wait(0.1):
            me = self.psutil.Process()
            for proc in [me, *me.children(recursive=True)]:
                try:
                    sockets = proc.net_connections(kind="inet")
                    command = " ".join(proc.cmdline()[:1])
                except (self.psutil.NoSuchProcess, self.psutil.AccessDenied):
                    continue
                for sock in sockets:
                    listening = sock.status == self.psutil.CONN_LISTEN
                    bound_udp = sock.type == 2 and sock.laddr  # SOCK_DGRAM
                    if listening or bound_udp:
                        kind = "tcp" if listening else "udp"
                        self.seen[(proc.pid, sock.laddr.ip, sock.laddr.port, kind)] = command


def test_local_batch_listens_on_loopback_only(tmp_path, ray_temp_dir, monkeypatch):
    ray = pytest.importorskip("ray")
    psutil = pytest.importorskip("psutil")  # Ray ships its own copy
    assert not ray.is_initialized()
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_TMPDIR", ray_temp_dir)
    # Two tasks that fail fast (empty folders fail validation) keep two workers busy.
    for name in ("anna", "bob"):
        (tmp_path / name).mkdir()
    manifest = tmp_path / "manifest.txt"
    manifest.write_text("anna\nbob\n")
    watcher = SocketWatcher(psutil)
    watcher.start()
    try:
        code = cli_main(["batch", str(manifest), "--out", str(tmp_path / "results"),
                         "--stages", "template", "--num-cpus", "2", "--eval-samples", "0"])
    finally:
        watcher.done.set()
        watcher.join()
    assert code == 0
    assert not ray.is_initialized()
    commands = set(watcher.seen.values())
    # The watcher saw Ray's own servers (the check is not vacuous). Workers whose task fails
    # at once can come and go between two polls, so they are checked when seen, not required.
    for part in ("gcs_server", "raylet"):
        assert any(part in command for command in commands), (part, commands)
    exposed = {key: command for key, command in watcher.seen.items()
               if not _is_loopback(key[1])}
    assert not exposed, f"sockets outside loopback: {exposed}"
