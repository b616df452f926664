"""Identification records (twin/io/records.py): CSV, NPZ and HDF5 read and checked; a record is data,
never code, and bad files are refused with the file and the reason named."""

from __future__ import annotations

import numpy as np
import pytest

from twin.core.errors import ConfigError
from twin.io import records
from twin.io.records import RECORD_COLUMNS, read_record, write_record_csv

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)


def _arrays(n=200, fs=1000.0):
    rng = np.random.default_rng(0)
    return {
        "t_s": np.arange(n) / fs,
        "drive_x_v": rng.standard_normal(n),
        "drive_y_v": np.zeros(n),
        "sensor_x_um": 0.1 * rng.standard_normal(n),
        "sensor_y_um": 0.01 * rng.standard_normal(n),
    }


def test_csv_round_trip(tmp_path):
    a = _arrays()
    p = write_record_csv(
        tmp_path / "r.csv",
        a["t_s"],
        np.column_stack([a["drive_x_v"], a["drive_y_v"]]),
        np.column_stack([a["sensor_x_um"], a["sensor_y_um"]]),
        digits=12,
    )
    assert p.read_text().splitlines()[0] == ",".join(RECORD_COLUMNS)
    r = read_record(p)
    assert r.n_samples == 200 and r.fs_hz == pytest.approx(1000.0) and r.duration_s == pytest.approx(0.2)
    assert np.allclose(r.drive_v[:, 0], a["drive_x_v"], rtol=1e-10) and np.allclose(r.sensor_um[:, 1], a["sensor_y_um"])


def test_csv_columns_in_any_order(tmp_path):
    a = _arrays()
    names = list(reversed(RECORD_COLUMNS))
    np.savetxt(
        tmp_path / "r.csv", np.column_stack([a[c] for c in names]), delimiter=",", header=",".join(names), comments=""
    )
    assert np.allclose(read_record(tmp_path / "r.csv").t_s, a["t_s"])


def test_npz_and_hdf5(tmp_path):
    h5py = pytest.importorskip("h5py")
    a = _arrays()
    np.savez(tmp_path / "r.npz", **a)
    assert read_record(tmp_path / "r.npz").n_samples == 200
    with h5py.File(tmp_path / "r.h5", "w") as f:
        g = f.create_group("run1")
        for c, v in a.items():
            d = g.create_dataset(c, data=v)
            d.attrs["units"] = {"t": "s", "d": "V", "s": "µm"}[c[0]]
    r = read_record(f"{tmp_path / 'r.h5'}:/run1")
    assert r.n_samples == 200 and np.allclose(r.sensor_um[:, 0], a["sensor_x_um"])


@pytest.mark.parametrize(
    "change, match",
    [
        (
            lambda a: a.__setitem__("sensor_x_um", np.where(np.arange(200) == 17, np.nan, a["sensor_x_um"])),
            "sensor_x_um has 1 non-finite values.*sample 17",
        ),
        (
            lambda a: a.__setitem__("t_s", np.r_[a["t_s"][:100], a["t_s"][100:] + 0.0005]),
            "t_s is not uniformly sampled: interval 99",
        ),
        (lambda a: a.__setitem__("sensor_y_um", a["sensor_y_um"] * 1e5), "sensor_y_um reaches.*is it in nm"),
        (lambda a: a.__setitem__("t_s", a["t_s"][::-1].copy()), "t_s does not increase"),
    ],
)
def test_bad_csv_values(tmp_path, change, match):
    a = _arrays()
    change(a)
    np.savetxt(
        tmp_path / "r.csv",
        np.column_stack([a[c] for c in RECORD_COLUMNS]),
        delimiter=",",
        header=",".join(RECORD_COLUMNS),
        comments="",
    )
    with pytest.raises(ConfigError, match=f"record .*r.csv: {match}"):
        read_record(tmp_path / "r.csv")


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        read_record(tmp_path / "missing.csv")
    (tmp_path / "r.mat").write_bytes(b"x")
    with pytest.raises(ConfigError, match="unknown file type '.mat'"):
        read_record(tmp_path / "r.mat")
    (tmp_path / "h.csv").write_text("time,u,y\n0,1,2\n")
    with pytest.raises(ConfigError, match="header row must name.*missing t_s"):
        read_record(tmp_path / "h.csv")
    (tmp_path / "t.csv").write_text(",".join(RECORD_COLUMNS) + "\n0,1,2,3,abc\n")
    with pytest.raises(ConfigError, match="not a numeric table"):
        read_record(tmp_path / "t.csv")
    a = _arrays(n=10)
    np.savez(tmp_path / "short.npz", **a)
    with pytest.raises(ConfigError, match="10 samples; a record needs at least 64"):
        read_record(tmp_path / "short.npz")
    a = _arrays()
    a["drive_y_v"] = a["drive_y_v"][:150]
    np.savez(tmp_path / "len.npz", **a)
    with pytest.raises(ConfigError, match="differ in length.*drive_y_v 150"):
        read_record(tmp_path / "len.npz")


def test_pickled_npz_is_refused(tmp_path):
    a = _arrays()
    a["drive_x_v"] = np.array([object()] * 200, dtype=object)
    np.savez(tmp_path / "p.npz", **a)
    with pytest.raises(ConfigError, match="drive_x_v holds Python objects.*not read"):
        read_record(tmp_path / "p.npz")


def test_oversized_files_are_refused_unread(tmp_path, monkeypatch):
    monkeypatch.setattr(records, "MAX_SAMPLES", 100)
    np.savez_compressed(tmp_path / "big.npz", **_arrays(n=200))
    with pytest.raises(ConfigError, match="big.npz: t_s holds 200 values, more than the 100.*not read"):
        read_record(tmp_path / "big.npz")
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "big.h5", "w") as f:
        for c, v in _arrays(n=200).items():
            f.create_dataset(c, data=v)
    with pytest.raises(ConfigError, match="holds 200 values, more than the 100"):
        read_record(tmp_path / "big.h5")


def test_hdf5_only_numeric_datasets(tmp_path):
    h5py = pytest.importorskip("h5py")
    a = _arrays()
    with h5py.File(tmp_path / "s.h5", "w") as f:
        for c, v in a.items():
            if c == "drive_y_v":
                f.create_dataset(c, data=np.array([b"0"] * 200))
            else:
                f.create_dataset(c, data=v)
    with pytest.raises(ConfigError, match="dataset 'drive_y_v' has type .*not plain numbers"):
        read_record(tmp_path / "s.h5")
    with h5py.File(tmp_path / "u.h5", "w") as f:
        for c, v in a.items():
            d = f.create_dataset(c, data=v)
        d.attrs["units"] = "nm"  # sensor_y_um in nm
    with pytest.raises(ConfigError, match="'sensor_y_um' has units 'nm'; its name says um"):
        read_record(tmp_path / "u.h5")
