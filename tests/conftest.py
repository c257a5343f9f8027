import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def variant():
    """Every test runs on the LLVM RGB variant (or $VOLCONE_VARIANT) with volcone's plugins registered."""
    import volcone

    return volcone.set_variant(os.environ.get("VOLCONE_VARIANT", "llvm_ad_rgb"))
