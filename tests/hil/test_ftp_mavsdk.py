"""MAVSDK's Ftp and ComponentMetadata plugins (PyPI ``mavsdk`` 4.x, the C++
library) against the real autopilot program: the directory listing, the
download of the metadata files (by ReadFile and by BurstReadFile) byte for
byte, the CRC32 comparison, a refused write, and the parameter metadata as
MAVSDK hands it to an application (issue 24, part 2)."""
from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x not installed (pip install '.[test]')")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.component_metadata import ComponentMetadataAsync  # noqa: E402
from mavsdk.asyncio.plugins.ftp import FtpAsync  # noqa: E402
from mavsdk.plugins.component_metadata import MetadataType  # noqa: E402
from mavsdk.plugins.ftp import FilesystemEntry  # noqa: E402

from autopilot.component_metadata import ComponentMetadata  # noqa: E402
from autopilot.configuration import AutopilotConfig  # noqa: E402
from autopilot.parameters import ParameterServer  # noqa: E402

from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402

pytestmark = pytest.mark.hil


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    port = free_udp_port()
    session = HilSession(tmp_path_factory.mktemp("ftp"), autopilot_args=["--gcs", f"127.0.0.1:{port}"]).start()
    yield session, port
    session.stop()


def served() -> dict[str, bytes]:
    """The files the autopilot serves, built here from the same configuration."""
    config = AutopilotConfig.load()
    params = ParameterServer.for_autopilot(config.section.to_dict(), lambda msg: None)
    return ComponentMetadata(params.definitions).files


async def _connect(port: int):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await mavsdk.first_autopilot(timeout_s=20.0)
    assert system is not None, "MAVSDK saw no autopilot within 20 s"
    return mavsdk, system


def test_mavsdk_ftp_lists_and_downloads_the_served_bytes(vehicle, tmp_path):
    _, port = vehicle
    files = served()

    async def run():
        mavsdk, system = await _connect(port)
        ftp = FtpAsync(system)
        root = await ftp.list_directory("/")
        listing = await ftp.list_directory("/metadata")
        got = {}
        for burst in (False, True):
            for name in files:
                target = tmp_path / ("burst" if burst else "read")
                target.mkdir(exist_ok=True)
                async for _result, _progress in ftp.download(f"/metadata/{name}", str(target), burst):
                    pass
                got[burst, name] = (target / name).read_bytes()
        local = tmp_path / "parameters.json"
        local.write_bytes(files["parameters.json"])
        identical = await ftp.are_files_identical(str(local), "/metadata/parameters.json")
        local.write_bytes(files["parameters.json"] + b" ")
        different = await ftp.are_files_identical(str(local), "/metadata/parameters.json")
        refused = None
        try:
            await ftp.remove_file("/metadata/general.json")
        except Exception as exc:  # noqa: BLE001 -- FtpError with the result MAVSDK mapped the NAK to
            refused = exc
        del ftp, system, mavsdk
        return root, listing, got, identical, different, refused

    root, listing, got, identical, different, refused = asyncio.run(asyncio.wait_for(run(), 120.0))
    kinds = FilesystemEntry.EntryType
    assert [(e.name, e.entry_type) for e in root.entries] == [("metadata", kinds.DIRECTORY)]
    assert sorted((e.name, e.entry_type, e.size_bytes) for e in listing.entries) == sorted(
        (name, kinds.FILE, len(data)) for name, data in files.items())
    for (burst, name), data in got.items():
        assert data == files[name], (burst, name, len(data), len(files[name]))
    assert identical is True and different is False
    assert refused is not None, "a remove on a read-only server must fail"
    print(f"remove refused: {refused}")


def test_mavsdk_component_metadata_gives_descriptions_and_units(vehicle):
    _, port = vehicle
    files = served()

    async def run():
        mavsdk, system = await _connect(port)
        metadata = ComponentMetadataAsync(system)
        await metadata.request_autopilot_component()
        for _ in range(100):
            try:
                data = await metadata.get_metadata(1, MetadataType.PARAMETER)
            except Exception:  # noqa: BLE001 -- NOT_AVAILABLE until the download finished
                await asyncio.sleep(0.2)
                continue
            return data.json_metadata
        return None

    text = asyncio.run(asyncio.wait_for(run(), 60.0))
    assert text is not None, "MAVSDK never had the parameter metadata"
    document = json.loads(text)
    assert document == json.loads(files["parameters.json"])
    params = {p["name"]: p for p in document["parameters"]}
    smc, horizon = params["SMC_K1"], params["MPC_HORIZON"]
    print(f"SMC_K1: {smc['shortDesc']!r} [{smc['units']}]; MPC_HORIZON: {horizon['shortDesc']!r} "
          f"[{horizon['units']}]")
    assert smc["shortDesc"] == "Sliding mode linear gain K1 (eq. 22; paper 50)" and smc["units"] == "kg"
    assert horizon["shortDesc"].startswith("MPC prediction horizon") and horizon["units"] == "steps"
    assert horizon["type"] == "Int32" and smc["type"] == "Float"
