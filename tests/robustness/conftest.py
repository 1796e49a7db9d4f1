"""The robustness tests use the server fixtures: settings on tmp_path, an admin client, a tiny survey."""

from tests.api.conftest import bundle_zip, client, session, settings, survey  # noqa: F401
