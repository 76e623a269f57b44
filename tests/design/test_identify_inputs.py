"""identify's refusals of bad input, each before any solve, naming the record, the column or the key."""

import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax.design.identification._identify import identify
from shimmy_jax.design.identification._records import Record, read_record

T = np.linspace(0.0, 0.2, 101)
PSI = 0.01 * np.cos(2 * np.pi * 22 * T)


@pytest.fixture
def start(standard_params):
    return standard_params


def _refused(records, params, free="K_psi", match=None, **kw):
    with pytest.raises(sj.ParameterError, match=match):
        identify(records, params, free, **kw)


def test_nan_unsorted_duplicate_times_refused(start):
    bad = T.copy()
    bad[5] = np.nan
    _refused(Record(bad, 20.0, {"psi": PSI}, "r1"), start, match=r"r1.*finite times in column 't'")
    bad = T.copy()
    bad[[5, 6]] = bad[[6, 5]]
    _refused(Record(bad, 20.0, {"psi": PSI}, "r1"), start, match=r"unsorted")
    bad = T.copy()
    bad[6] = bad[5]
    _refused(Record(bad, 20.0, {"psi": PSI}, "r1"), start, match=r"duplicate time")
    vals = PSI.copy()
    vals[3] = np.nan
    _refused(Record(T, 20.0, {"psi": vals}, "r1"), start, match=r"finite values in column 'psi'")


def test_unknown_channel_and_speeds_refused(start):
    _refused(Record(T, 20.0, {"psy": PSI}, "r1"), start, match=r"column 'psy' is not a state or output")
    _refused(Record(T, 400.0, {"psi": PSI}, "r1"), start, match=r"r1.*column 'V'")
    _refused(Record(T, np.full(T.size, -1.0), {"psi": PSI}, "r1"), start, match=r"column 'V'")


def test_free_keys_refused(start):
    rec = Record(T, 20.0, {"psi": PSI}, "r1")
    _refused(rec, start, free="K_psy", match=r"unknown parameter 'K_psy'.*did you mean 'K_psi'")
    _refused(rec, start, free="F_z", load_rule=True, match=r"F_z.*load rule")
    _refused(rec, start, free="K_psi,K_psi", match=r"twice")
    _refused(rec, start, free="M_friction", match=r"nonzero")
    _refused(rec, start, free=[], match=r"free")


def test_too_few_samples_refused(start):
    short = Record(T[:6], 20.0, {"psi": PSI[:6]}, "short")
    _refused(short, start, match=r"short.*more samples than the record's 7 unknown initial states")
    _refused(Record(T[:9], 20.0, {"psi": PSI[:9]}, "r9"), start, free="K_psi,C_psi,sigma", match=r"r9.*unknowns")


def test_options_refused(start):
    rec = Record(T, 20.0, {"psi": PSI}, "r1")
    _refused(rec, start, initial="zero", match=r"initial")
    _refused(rec, start, method="triple", match=r"method")
    _refused(rec, start, noise={"delta": 1e-4}, match=r"noise.*channel of the records: psi")
    _refused(rec, start, noise={"psi": -1.0}, match=r"positive")


def test_read_record_refusals(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("t,psi\n0,1\n")
    with pytest.raises(sj.ParameterError, match=r"a.csv.*no column 'V'"):
        read_record(p)
    p.write_text("t,V,psi\n0,20,1\n0.1,20,x\n")
    with pytest.raises(sj.ParameterError, match=r"a.csv.*row 3 holds 'x'.*column 'psi'"):
        read_record(p)
    p.write_text("t [s],V [m/s],psi [rad],delta\n0,20,1,\n0.1,20,,2\n0.2,20,3,4\n")
    rec = read_record(p)
    assert rec.speed == 20.0
    np.testing.assert_array_equal(rec.channel("psi")[0], [0.0, 0.2])
    np.testing.assert_array_equal(rec.channel("delta")[1], [2.0, 4.0])
