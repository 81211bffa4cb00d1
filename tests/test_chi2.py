"""The chi-square quantiles of emse3_cli.chi2 against scipy's (an independent implementation)."""
import pytest
from scipy.stats import chi2

from emse3_cli import chi2 as C
from emse3_cli.select.config import RefineConfig


@pytest.mark.parametrize("value,p,dof,digits", [
    (C.CHI2_3_99, 0.99, 3, 3), (C.CHI2_6_95, 0.95, 6, 12), (C.CHI2_6_99, 0.99, 6, 3),
    (C.CHI2_6_999, 0.999, 6, 3)])
def test_each_constant_is_scipys_quantile(value, p, dof, digits):
    assert value == pytest.approx(chi2.ppf(p, dof), abs=0.6 * 10.0 ** -digits)


def test_the_gate_default_is_the_3_dof_99_percent_quantile():
    assert RefineConfig().gate_chi2 == C.CHI2_3_99


@pytest.mark.parametrize("dof,rel", [(3, 0.035), (6, 0.02), (12, 0.01), (30, 0.01)])
@pytest.mark.parametrize("p", [0.9, 0.95, 0.99, 0.999, 0.9999])
def test_wilson_hilferty_within_its_stated_accuracy(p, dof, rel):
    assert C.chi2_quantile(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=rel)
