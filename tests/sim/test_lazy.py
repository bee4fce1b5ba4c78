"""``percorr.sim`` loads its names on first use: the vehicle model alone pulls in no scipy."""

from __future__ import annotations

import json
import subprocess
import sys

import percorr.sim
import percorr.sim.camera


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.strip()


def test_vehicle_alone_loads_neither_scipy_nor_the_camera() -> None:
    code = (
        "import json, sys; import percorr.sim.vehicle; "
        "print(json.dumps({m: m in sys.modules for m in "
        "('scipy', 'percorr.sim.camera', 'percorr.sim.render', 'percorr.sim.world')}))"
    )
    loaded = json.loads(_run(code))
    assert loaded == dict.fromkeys(loaded, False)


def test_every_name_in_all_resolves() -> None:
    code = (
        "import percorr.sim as s, percorr.sim.camera as c; "
        "missing = [n for m in (s, c) for n in m.__all__ if getattr(m, n, None) is None]; "
        "print(','.join(missing) or 'ok')"
    )
    assert _run(code) == "ok"
    for name in percorr.sim.__all__:
        assert getattr(percorr.sim, name) is not None, name
    assert set(percorr.sim.__all__) <= set(dir(percorr.sim))


def test_camera_keeps_exporting_the_renderer_and_the_scene() -> None:
    from percorr.sim.camera import Renderer, Scene, make_scene
    from percorr.sim.render import Renderer as HomeRenderer
    from percorr.sim.scene import Scene as HomeScene

    assert Renderer is HomeRenderer and Scene is HomeScene and callable(make_scene)
    assert percorr.sim.Renderer is HomeRenderer
    assert set(percorr.sim.camera.__all__) <= set(dir(percorr.sim.camera))


def test_unknown_names_raise_attribute_error() -> None:
    for module in (percorr.sim, percorr.sim.camera):
        assert not hasattr(module, "NoSuchName")
