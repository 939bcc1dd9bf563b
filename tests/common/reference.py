"""Independent references for the test scripts (itk-rtk, pydicom, ITK's reader).

A reference that is missing skips the test (exit 77) on a developer's machine; where
references are required (CI=true, or CT4D_REQUIRE_REFERENCES=1 as bench/run_gpu.sh
sets it) it fails the test (exit 1), naming what is missing and how to install it.
"""
import os
import sys

SKIP = 77


def required():
    """True where a missing reference is a failure."""
    return os.environ.get("CI") == "true" or os.environ.get("CT4D_REQUIRE_REFERENCES") == "1"


def missing(what, err):
    """Skip (exit 77) or fail (exit 1) for a missing reference `what`."""
    msg = "%s not importable by %s (%s); scripts/setup.sh installs it" % (what, sys.executable, err)
    if required():
        print("FAIL: %s; references are required here (CI=true or CT4D_REQUIRE_REFERENCES=1)" % msg)
        sys.exit(1)
    print("skip: " + msg)
    sys.exit(SKIP)


def rtk():
    """(itk, itk.RTK), or skip/fail."""
    try:
        import itk
        from itk import RTK
    except Exception as e:  # noqa: BLE001
        missing("itk-rtk", e)
    return itk, RTK


def module(name, what=None):
    """The module `name` (a reference reader such as pydicom), or skip/fail."""
    import importlib
    try:
        return importlib.import_module(name)
    except Exception as e:  # noqa: BLE001
        missing(what or name, e)
