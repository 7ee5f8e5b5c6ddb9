"""The Hydra configs of the command-line programs: where they are (``CONF_DIR``) and the resolver they use.

``CONF_DIR`` is the one home of the repository's ``conf/`` folder for every entry point, test and notebook:
an absolute path (str), usable as ``@hydra.main(config_path=CONF_DIR)`` and
``hydra.initialize_config_dir(config_dir=CONF_DIR)``. ``conf/`` stays at the top of the repository and ships
inside the wheel as ``ssd6d/conf/`` (pyproject.toml maps the package ``ssd6d.conf`` onto ``conf/``), so:

- an installed wheel (``pip install .``): ``<site-packages>/ssd6d/conf``;
- a source tree (a checkout, ``pip install -e .``, whose package is this folder): ``<repository>/conf``.

``${ssd6d_required:"what is expected"}`` (registered on import): a setting with no default that the command
line must give, as ``???`` but failing with a message that says what to give, e.g. ``conf/exp/tejani.yaml``'s
``data.root``: "data.root is not set: BOP's IC-MI dataset folder ...".

``${ssd6d_camera:${camera}}`` (registered on import): the top-level ``camera=`` of ``conf/dataset/custom.yaml``
as ``data.camera`` takes it (``camera_setting``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, NoReturn

from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

_PACKAGE_DIR = Path(__file__).resolve().parent


def _conf_dir() -> Path:
    """The wheel's ``ssd6d/conf`` when installed, else the source tree's ``conf/`` beside the package."""
    for candidate in (_PACKAGE_DIR / "conf", _PACKAGE_DIR.parent / "conf"):
        if (candidate / "train.yaml").is_file():
            return candidate
    raise FileNotFoundError(
        f"no Hydra configs: neither {_PACKAGE_DIR / 'conf'} (an installed wheel) nor {_PACKAGE_DIR.parent / 'conf'} "
        "(a source tree) holds train.yaml; reinstall the package (pip install .) or restore conf/"
    )


CONF_DIR = str(_conf_dir())


def required(what: str, *, _node_) -> NoReturn:
    """The ``ssd6d_required`` resolver: always raises, naming the setting and ``what`` it expects."""
    raise ValueError(f"{_node_._get_full_key(None)} is not set: {what}")


OmegaConf.register_new_resolver("ssd6d_required", required, replace=True)


def camera_setting(camera: Any) -> str | dict | None:
    """The ``ssd6d_camera`` resolver: a ``camera=`` setting as ``data.camera`` (``ssd6d.data.camera.dataset_camera``)
    takes it. A path (a camera.json or a photo) is made absolute from the folder the command runs in, where
    people type it from (``data.camera``'s own paths are the dataset root's, as BOP's); fields
    (``camera.fx=...``) pass as they are, those left null dropped, so a missing one is named; null, or every
    field null, is null: the dataset's own camera.json."""
    if camera is None:
        return None
    if isinstance(camera, (DictConfig, Mapping)):
        fields = {key: value for key, value in dict(camera).items() if value is not None}
        return fields or None
    return str(Path(to_absolute_path(str(camera))))


OmegaConf.register_new_resolver("ssd6d_camera", camera_setting, replace=True)
