"""This user's iceoryx2 domain (PROTOCOL.md section 1; docs/security.md).

The config differs from iceoryx2's defaults in two fields: ``global.root_path`` is
``/tmp/quadstep-<uid>/iceoryx2`` (or ``$QUADSTEP_IOX_ROOT/iceoryx2``) and ``global.prefix`` is
``qs<uid>_``. Both directories must be real directories of this user with mode 0700; whoever starts
first creates them.
"""

import os
import stat
from typing import List, Optional, Tuple

SHM_DIR = "/dev/shm"


class DomainError(Exception):
    """The domain is not this user's alone; start-up is refused (exit 4)."""


def uid() -> int:
    return os.geteuid()


def directories(env: Optional[dict] = None) -> Tuple[str, str]:
    """(base, root): the directory that holds the root, and iceoryx2's root path itself."""
    env = os.environ if env is None else env
    base = env.get("QUADSTEP_IOX_ROOT") or f"/tmp/quadstep-{uid()}"
    base = os.path.abspath(base)
    return base, os.path.join(base, "iceoryx2")


def prefix() -> str:
    return f"qs{uid()}_"


def _ensure_private_dir(path: str) -> None:
    try:
        os.mkdir(path, 0o700)
        # mkdir's mode is masked by the umask; say it outright.
        os.chmod(path, 0o700)
    except FileExistsError:
        pass
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise DomainError(
            f"{path} is not a directory (a link or a file); remove it or set QUADSTEP_IOX_ROOT"
        )
    if st.st_uid != uid():
        raise DomainError(
            f"{path} belongs to uid {st.st_uid}, not to uid {uid()}; "
            "run as that user or set QUADSTEP_IOX_ROOT"
        )
    mode = stat.S_IMODE(st.st_mode)
    if mode != 0o700:
        raise DomainError(
            f"{path} has mode {mode:04o}, not 0700; fix it with `chmod 700 {path}` "
            "or set QUADSTEP_IOX_ROOT"
        )


def prepare(env: Optional[dict] = None) -> str:
    """Creates or checks both directories; returns the root path. Raises DomainError."""
    base, root = directories(env)
    _ensure_private_dir(base)
    _ensure_private_dir(root)
    return root


def _shm_entries(pfx: str) -> List[str]:
    try:
        return [n for n in os.listdir(SHM_DIR) if n.startswith(pfx)]
    except FileNotFoundError:
        return []


def check_shm(pfx: Optional[str] = None) -> None:
    """Every /dev/shm entry of the prefix must be this user's; iceoryx2's node-id management
    segment (created 0666 by iceoryx2 0.10) is made 0600. Raises DomainError."""
    pfx = prefix() if pfx is None else pfx
    for name in _shm_entries(pfx):
        path = os.path.join(SHM_DIR, name)
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            continue  # removed meanwhile (a peer's cleanup)
        if st.st_uid != uid():
            raise DomainError(
                f"{path} belongs to uid {st.st_uid}, not to uid {uid()}: another user planted it "
                "under this user's prefix; set QUADSTEP_IOX_ROOT does not help here, ask root "
                "to remove it"
            )
        if name.endswith(".global_mgmt") and stat.S_IMODE(st.st_mode) & 0o077:
            os.chmod(path, 0o600)


def config(root: str, pfx: Optional[str] = None):
    """iceoryx2's default config with this domain's root path and prefix."""
    import iceoryx2 as iox2

    cfg = iox2.config.default()
    cfg.global_cfg.root_path = iox2.Path.new(root)
    cfg.global_cfg.prefix = iox2.FileName.new(prefix() if pfx is None else pfx)
    return cfg
