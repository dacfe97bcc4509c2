"""The launch files (ROS 2 XML launch format) reference only what exists and set only declared parameters.

There is no ``ros2 launch`` here, so the files are parsed with the XML format's own rules
(``<arg>`` defaults, ``<let>``, ``$(var ...)``, ``$(find-pkg-share ...)``), and then every node
they start is started for real, as the launch would start it (its parameter files, its inline
parameters, its remaps), and asked over the ROS parameter services which parameters it declared:
every parameter the launch sets — in a file or inline — must be one of them, and the inline values
must be what the node reports.
"""
from __future__ import annotations

import re
import socket
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from ductopus_ros import names
from ductopus_ros.core.util.params import flatten, read_parameter_file
from harness import LIB, ROOT, NodeProcess, wait_until

LAUNCH = ROOT / "launch"
FILES = ["ductopus_sim.launch.xml", "ductopus_hardware.launch.xml"]
SHARE = ROOT / "install" / "ductopus_ros" / "share" / "ductopus_ros"
PKG = "ductopus_ros"
KNOWN_NAMES = {v for k, v in vars(names).items() if k.isupper() and isinstance(v, str)}
SUBST = re.compile(r"\$\((var|find-pkg-share) ([^)]+)\)")


def resolve(text: str, scope: dict[str, str]) -> str:
    def one(m: re.Match) -> str:
        kind, what = m.group(1), m.group(2).strip()
        if kind == "var":
            assert what in scope, f"$(var {what}) is not a declared <arg> or <let>"
            return scope[what]
        assert what == PKG, f"$(find-pkg-share {what}): only {PKG} is ours"
        return str(SHARE)
    out = SUBST.sub(one, text)
    assert "$(" not in out, f"unsupported substitution left in {text!r}"
    return out


def parse(path: Path) -> list[dict]:
    """Nodes of a launch file with everything resolved from the <arg> defaults."""
    root = ET.parse(path).getroot()
    assert root.tag == "launch"
    scope: dict[str, str] = {}
    nodes = []
    for el in root:
        if el.tag == "arg":
            assert "default" in el.attrib, f"{path.name}: arg {el.get('name')} needs a default"
            scope[el.get("name")] = resolve(el.get("default"), scope)
        elif el.tag == "let":
            scope[el.get("name")] = resolve(el.get("value"), scope)
        elif el.tag == "node":
            node = {"pkg": el.get("pkg"), "exec": el.get("exec"), "name": el.get("name"),
                    "args": resolve(el.get("args", ""), scope), "files": [], "params": {},
                    "remaps": {}}
            for child in el:
                if child.tag == "param" and "from" in child.attrib:
                    node["files"].append(Path(resolve(child.get("from"), scope)))
                elif child.tag == "param":
                    node["params"][child.get("name")] = yaml.safe_load(resolve(child.get("value"), scope))
                elif child.tag == "remap":
                    node["remaps"][child.get("from")] = child.get("to")
                else:
                    raise AssertionError(f"{path.name}: unexpected <{child.tag}> in node {node['name']}")
            nodes.append(node)
        else:
            raise AssertionError(f"{path.name}: unexpected top-level <{el.tag}>")
    return nodes


def all_nodes() -> list[tuple[str, dict]]:
    return [(f, n) for f in FILES for n in parse(LAUNCH / f)]


@pytest.mark.parametrize("launch_file", FILES)
def test_every_executable_file_and_remap_exists(launch_file):
    nodes = parse(LAUNCH / launch_file)
    exes = {n["exec"] for n in nodes}
    # the graph of the paper: ingest, control, allocation, slots, board link, recorder
    assert {"mocap_ingest", "attitude_controller", "actuator_allocator", "slot_manager",
            "mavlink_bridge", "bag_record"} <= exes
    assert ("sim" in exes) == ("sim" in launch_file)
    for n in nodes:
        assert n["pkg"] == PKG
        assert (LIB / n["exec"]).is_file(), f"{launch_file}: executable {n['exec']} is not installed"
        for f in n["files"]:
            assert f.is_file(), f"{launch_file}: {n['exec']}: parameter file {f} does not exist"
            src = ROOT / "config" / f.name
            assert src.is_file() and src.read_text() == f.read_text(), (
                f"{f} differs from config/{f.name}: re-run scripts/setup")
        for a, b in n["remaps"].items():
            assert a in KNOWN_NAMES, f"{launch_file}: remap of {a}, which is not a name in names.py"
            assert b.endswith(a) or b in KNOWN_NAMES


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _loopback(params: dict) -> dict:
    """Same keys, but ports and devices that cannot clash with other runs or need hardware."""
    out = dict(params)
    for k in params:
        if k.endswith("_port"):
            out[k] = _free_port()
        if k in ("board.connection",):
            out[k] = f"udpin:127.0.0.1:{_free_port()}"
        if k == "link.connection":
            out[k] = f"udpout:127.0.0.1:{_free_port()}"
    return out


def test_parameters_set_by_the_launch_files_are_declared_by_the_nodes(peer, procs):
    from rcl_interfaces.srv import GetParameters, ListParameters

    started = []
    for i, (launch_file, n) in enumerate(all_nodes()):
        if n["exec"] == "bag_record":
            continue   # a recorder with ros2-bag-style arguments; it declares nothing we set
        ns = f"/launchcheck{i}"
        proc = NodeProcess(n["exec"], name=n["name"], namespace=ns, vehicle_params=False,
                           params_files=n["files"], params=_loopback(n["params"]),
                           remaps=n["remaps"])
        procs.append(proc.start())
        started.append((launch_file, n, ns, proc))
    for launch_file, n, ns, proc in started:
        proc.wait_discoverable(peer, timeout=60.0)
        base = f"{ns}/{n['name']}"
        reply = wait_until(lambda base=base: peer.call(ListParameters, f"{base}/list_parameters",
                                                       ListParameters.Request(), timeout=20.0),
                           30.0, 0.5, f"{base}/list_parameters")
        declared = set(reply.result.names)
        wanted: dict[str, str] = {}
        for f in n["files"]:
            for key in read_parameter_file(f, f"{ns}/{n['name']}"):
                wanted[key] = f.name
            # node-specific entries (`/**/name`, `name`) as rcl applies them
            doc = yaml.safe_load(f.read_text())
            for entry, body in doc.items():
                if entry.rstrip("/").endswith(n["name"]):
                    for key in flatten(body.get("ros__parameters") or {}):
                        wanted[key] = f.name
        for key in n["params"]:
            wanted[key] = "inline <param>"
        missing = sorted(f"{k} (from {src})" for k, src in wanted.items() if k not in declared)
        assert not missing, (f"{launch_file}: {n['exec']} does not declare {', '.join(missing)}; "
                             f"it declares {sorted(declared)}")
        # inline values reach the node (ports and devices were swapped for loopback ones)
        check = {k: v for k, v in n["params"].items()
                 if not k.endswith("_port") and k not in ("board.connection", "link.connection")}
        if check:
            got = peer.call(GetParameters, f"{base}/get_parameters",
                            GetParameters.Request(names=list(check)), timeout=20.0)
            for (k, v), pv in zip(check.items(), got.values, strict=True):
                value = {1: pv.bool_value, 2: pv.integer_value, 3: pv.double_value,
                         4: pv.string_value}.get(pv.type)
                if isinstance(v, float) or isinstance(value, float):
                    assert value == pytest.approx(float(v)), \
                        f"{n['exec']}: {k} = {value!r}, launch sets {v!r}"
                else:
                    assert value == v, f"{n['exec']}: {k} = {value!r}, launch sets {v!r}"
    for _, _, _, proc in started:
        proc.stop_clean(timeout=20.0)
