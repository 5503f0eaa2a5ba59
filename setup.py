"""Which packages install: found by setuptools, never listed (the rest of the
packaging is pyproject.toml).

pyproject.toml's `packages` is either a list or one `find` table, and `find`
names a package after its folder: cli/ would install as `cli`, not `palro_cli`
(package-dir only says where a named package lives, it is not searched). So
each installed name's folder is searched here and its packages named under it:
a new package (a service's, a subpackage of cli/) installs with no line anywhere.
"""

from setuptools import find_packages, setup

# Installed name -> folder. The protobuf bindings live beside their .proto
# files and import each other as `palro.v1`, so proto/palro installs as
# `palro`; cli/ and sim/ install under this project's names so they never
# collide with another package called `cli` or `sim`; the shipped
# choreographies travel as the data package `palro_choreo`
# (palro_svc.recorder.choreo.shipped finds them with importlib.resources).
FOLDERS = {"palro": "proto/palro", "palro_svc": "palro_svc", "palro_cli": "cli", "palro_sim": "sim",
           "palro_choreo": "choreo"}

setup(package_dir=FOLDERS,
      packages=[p for name, folder in FOLDERS.items()
                for p in (name, *(f"{name}.{sub}" for sub in find_packages(folder)))])
