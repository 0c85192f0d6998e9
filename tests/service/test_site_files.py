"""`heron init DIR`: the example configs and the Phoebus screen the package ships, copied out for a site."""

from __future__ import annotations

import pytest
import structlog

from service import site_files
from service.cli import main
from service.config import RunConfig


@pytest.fixture(autouse=True)
def _unconfigured_logging():
    yield
    structlog.reset_defaults()


def test_init_writes_the_shipped_files_and_never_overwrites_unasked(tmp_path, capsys):
    site = tmp_path / "site"
    assert main(["init", str(site)]) == 0
    names = {p.relative_to(site).as_posix() for p in site.rglob("*") if p.is_file()}
    configs = ("injector_9d", "injector_9d_constrained", "injector_13d", "amis", "fel73")
    assert names == {*(f"configs/{c}.yaml" for c in configs), "phoebus/heron.bob"}
    assert (site / "phoebus" / "heron.bob").read_bytes() == site_files.PHOEBUS_SCREEN.read_bytes()
    assert RunConfig.from_yaml(site / "configs" / "injector_9d.yaml").prior.model == "injector"
    assert f"heron serve --configs {site / 'configs'}" in capsys.readouterr().out
    (site / "configs" / "amis.yaml").write_text("# edited for the site\n")
    assert main(["init", str(site)]) == 2
    err = capsys.readouterr().err
    assert "amis.yaml" in err and "--force" in err
    assert (site / "configs" / "amis.yaml").read_text() == "# edited for the site\n"
    assert main(["init", str(site), "--force"]) == 0
    assert (site / "configs" / "amis.yaml").read_bytes() == (site_files.CONFIGS / "amis.yaml").read_bytes()
