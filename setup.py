"""Build hook: the wheel carries the top-level deploy/ folder as ohsn_common/deploy/.

deploy/ stays at the top of the repository, where operators look for the profiles and
Zenoh configs; an installed package has no source tree, so the wheel needs its own copy
(ohsn_common/paths.py finds either). package-data cannot reach outside a package, and
data-files would install under sys.prefix, which the code would then have to guess.
Everything else is in pyproject.toml.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DEPLOY = Path("deploy")  # setuptools runs this file from the project root


class BuildPyWithDeploy(build_py):
    def run(self) -> None:
        super().run()
        if self.editable_mode:  # an editable install reads the checkout's deploy/ itself
            return
        if not DEPLOY.is_dir():  # e.g. an sdist without MANIFEST.in: a wheel without profiles
            raise SystemExit("setup.py: no deploy/ folder to put into the wheel")
        target = Path(self.build_lib, "ohsn_common", "deploy")
        for src in sorted(DEPLOY.rglob("*")):
            if src.is_file():
                dst = target / src.relative_to(DEPLOY)
                self.mkpath(str(dst.parent))
                self.copy_file(str(src), str(dst))


setup(cmdclass={"build_py": BuildPyWithDeploy})
