"""Shared pytest fixtures for flexjoint.

ROS domain isolation scheme (how test runs and node tests stay apart)
======================================================================

Valid IDs.  Only the Linux-safe domain IDs are used: 1..101 and 215..232 (119 IDs).  0 is left
to interactive use (it is everyone's default); 102..214 collide with the ephemeral port range and
233+ overflow the UDP port range.

Per run.  ``make test`` (and so ``.ci/run``) exports ``ROS_DOMAIN_ID`` when it is unset, derived
from the pid of the shell make starts: ``VALID_DOMAIN_IDS[pid % 119]``, and always
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.  When this conftest is imported it *claims* that ID
(or, when pytest is run directly with no ID, one derived from pytest's own pid) by taking an
exclusive ``flock`` on ``$TMPDIR/flexjoint-ros-domains/<id>.lock``; if another flexjoint test
run on this machine holds it, the next free valid ID is taken instead and ``ROS_DOMAIN_ID`` is
rewritten.  The session ID is :data:`SESSION_DOMAIN_ID`.  This conftest also forces
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and drops ``ROS_STATIC_PEERS`` and the deprecated
``ROS_LOCALHOST_ONLY``, so no test ever discovers (or sends to) anything off this machine.

Per node test.  The function-scoped fixture :func:`ros_domain_id` claims a further ID (locked
the same way, never the session ID, never one held by another run), walking the valid IDs from
the session ID onwards, so the node tests of one run get *distinct* IDs; an ID is handed out
again within a run only after all 118 others have been (its earlier test has ended and released
it by then).  The fixture sets ``ROS_DOMAIN_ID`` in ``os.environ`` for the test's duration, so
``rclpy.init()`` in the test process and every subprocess the test starts (with the inherited
environment, or with :func:`ros_test_env`) join that domain.  Locks die with the process, so a
killed run leaves nothing held.

Other helpers may add fixtures below the delimited section.
"""

from __future__ import annotations

# ==== BEGIN ROS domain isolation (packaging) =====================================================
import errno
import fcntl
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

#: Linux-safe ROS domain IDs used by the tests (0 excluded: it is everyone's default).
VALID_DOMAIN_IDS: tuple[int, ...] = tuple(range(1, 102)) + tuple(range(215, 233))

#: Where the per-ID lock files live (shared by every flexjoint test run on this machine).
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "flexjoint-ros-domains"


def domain_from_seed(seed: int) -> int:
    """The valid domain ID for ``seed`` (a pid): the same mapping as the Makefile's."""
    return VALID_DOMAIN_IDS[seed % len(VALID_DOMAIN_IDS)]


class DomainPool:
    """Hands out ROS domain IDs that no other flexjoint test run on this machine holds."""

    def __init__(self, lock_dir: Path = DOMAIN_LOCK_DIR) -> None:
        self.lock_dir = Path(lock_dir)
        self._held: dict[int, int] = {}  # domain id -> fd holding its flock
        self._cursor = 0  # index into VALID_DOMAIN_IDS where the next search starts

    @property
    def held(self) -> frozenset[int]:
        return frozenset(self._held)

    def _try_lock(self, domain_id: int) -> bool:
        self.lock_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_dir / f"{domain_id}.lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return False
            raise
        self._held[domain_id] = fd
        return True

    def claim(self, preferred: int | None = None) -> int:
        """Lock and return a free ID: ``preferred`` if free, else the next free one after it.

        Without ``preferred`` the search starts after the last ID this pool handed out, so
        successive claims cycle through all valid IDs before any is repeated.
        """
        n = len(VALID_DOMAIN_IDS)
        if preferred is not None and preferred in VALID_DOMAIN_IDS:
            start = VALID_DOMAIN_IDS.index(preferred)
        else:
            start = self._cursor
        for k in range(n):
            i = (start + k) % n
            domain_id = VALID_DOMAIN_IDS[i]
            if domain_id not in self._held and self._try_lock(domain_id):
                self._cursor = (i + 1) % n
                return domain_id
        raise RuntimeError(
            f"all {n} ROS domain IDs are in use by this or other flexjoint test runs "
            f"(locks in {self.lock_dir})"
        )

    def release(self, domain_id: int) -> None:
        fd = self._held.pop(domain_id, None)
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def ros_test_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """An environment for a subprocess that must join ``domain_id`` and stay on this machine."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


_SESSION_MARK = "FLEXJOINT_TEST_SESSION_DOMAIN"  # "<pid>:<id>": this process already claimed


def _claim_session_domain(pool: DomainPool) -> int:
    # conftest imported a second time in this process (under another module name): keep the ID
    # (its lock stays held by the first import's pool, so this pool's claims skip it too)
    pid, _, claimed = os.environ.get(_SESSION_MARK, "").partition(":")
    if pid == str(os.getpid()) and claimed.isdigit():
        return int(claimed)
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    preferred = int(raw) if raw.isdigit() and int(raw) in VALID_DOMAIN_IDS else None
    if preferred is None:
        preferred = domain_from_seed(os.getpid())
    domain_id = pool.claim(preferred)
    os.environ.update(ros_test_env(domain_id))
    for name in ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY"):
        os.environ.pop(name, None)
    os.environ[_SESSION_MARK] = f"{os.getpid()}:{domain_id}"
    return domain_id


DOMAIN_POOL = DomainPool()
#: This run's domain: what every test and subprocess not using ``ros_domain_id`` joins.
SESSION_DOMAIN_ID: int = _claim_session_domain(DOMAIN_POOL)


@pytest.fixture
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS domain ID of this test's own (distinct within the run), set in ``os.environ``."""
    domain_id = DOMAIN_POOL.claim()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        yield domain_id
    finally:
        DOMAIN_POOL.release(domain_id)


# ==== END ROS domain isolation (packaging) =======================================================


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the numba kernels (or load them from the cache) before any test: a kernel edited
    since ``make venv`` would otherwise be compiled inside the first node a test starts, whose
    start-up deadlines that does not fit (flexjoint_common/jit.py)."""
    from flexjoint_common import jit

    if jit.ENABLED:
        try:
            jit.warm_up()
        except Exception as exc:  # the kernel's own tests fail and say why
            print(f"conftest: numba warm-up failed: {type(exc).__name__}: {exc}")
