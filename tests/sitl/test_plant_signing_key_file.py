"""A key set by SETUP_SIGNING is stored in the plant's --signing-key file (atomically, mode 0600),
as PX4 keeps its key across reboots; mavwire.signing.store_key itself."""

from __future__ import annotations

import logging
import os
import stat
import time
from pathlib import Path

import pytest

from mavwire.codec import Encoder, mavlink
from mavwire.errors import WireInputError
from mavwire.link import Endpoint
from mavwire.signing import Signer, load_key, store_key
from sitl_plant import cli
from sitl_plant.server import Plant, PlantConfig

OLD = bytes(range(32))
NEW = bytes(range(100, 132))


def plant_with_key_file(path: Path) -> Plant:
    return Plant(PlantConfig(endpoints=[Endpoint("udpin", "udpin:127.0.0.1:0", "127.0.0.1", 0)], profile="ideal",
                             signing_key=load_key(path), signing_key_file=path))


def setup_signing(plant: Plant, key: bytes, signed_with: bytes | None) -> None:
    """SETUP_SIGNING(``key``) arriving on the API link, signed with ``signed_with`` (None: unsigned)."""
    enc = Encoder(42, 190, Signer(signed_with, time.time) if signed_with is not None else None)
    frame = enc.pack(mavlink.MAVLink_setup_signing_message(1, 1, list(key), 0))
    lk = plant.links[0]
    for m in lk.decoder.decode(frame):
        plant._handle(lk, m)


def test_a_key_set_by_setup_signing_is_stored_in_the_key_file_in_its_form(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_text(OLD.hex() + "\n")
    os.chmod(path, 0o644)
    plant = plant_with_key_file(path)
    try:
        setup_signing(plant, NEW, signed_with=None)  # unsigned while a key is set: refused, nothing stored
        assert plant.signer.key == OLD and path.read_text() == OLD.hex() + "\n"
        setup_signing(plant, NEW, signed_with=OLD)
        assert plant.signer.key == NEW
        assert path.read_text() == NEW.hex() + "\n" and load_key(path) == NEW
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert sorted(p.name for p in tmp_path.iterdir()) == ["key"]  # no temporary file left
    finally:
        plant.close()
    plant = plant_with_key_file(path)  # the next start signs with the new key
    try:
        assert plant.signer.key == NEW
        setup_signing(plant, bytes(32), signed_with=NEW)  # signing turned off: not stored
        assert plant.signer is None and load_key(path) == NEW
    finally:
        plant.close()


def test_a_raw_key_file_stays_raw(tmp_path: Path) -> None:
    path = tmp_path / "key.bin"
    path.write_bytes(OLD)
    plant = plant_with_key_file(path)
    try:
        setup_signing(plant, NEW, signed_with=OLD)
        assert path.read_bytes() == NEW
    finally:
        plant.close()


def test_a_key_file_that_cannot_be_written_is_logged_and_the_new_key_holds(tmp_path: Path, caplog) -> None:
    folder = tmp_path / "gone"
    folder.mkdir()
    path = folder / "key"
    path.write_bytes(OLD)
    plant = plant_with_key_file(path)
    path.unlink()
    folder.rmdir()
    try:
        with caplog.at_level(logging.ERROR, logger="sitl_plant.server"):
            setup_signing(plant, NEW, signed_with=OLD)
        assert plant.signer.key == NEW
        assert f"{path}: cannot store the signing key" in caplog.text
    finally:
        plant.close()


def test_the_command_line_key_file_is_where_the_plant_stores(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_bytes(OLD)
    config = cli.build_config(cli._parser().parse_args(["--signing-key", str(path)]))
    assert config.signing_key == OLD and Path(config.signing_key_file) == path
    assert cli.build_config(cli._parser().parse_args([])).signing_key_file is None


def test_store_key_replaces_the_file_whole_or_not_at_all(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "key"
    path.write_bytes(OLD)

    def fail(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(WireInputError, match="cannot store the signing key: No space left on device"):
        store_key(path, NEW)
    assert path.read_bytes() == OLD and sorted(p.name for p in tmp_path.iterdir()) == ["key"]
    monkeypatch.undo()
    with pytest.raises(WireInputError, match="32 bytes"):
        store_key(path, NEW[:16])
    store_key(tmp_path / "fresh", NEW)  # no file yet: raw bytes, owner only
    assert (tmp_path / "fresh").read_bytes() == NEW
    assert stat.S_IMODE((tmp_path / "fresh").stat().st_mode) == 0o600
