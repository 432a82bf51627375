"""Map the repository's top-level folders to the import names ``cvarl.<folder>``.

The role folders sit at the repository root; every package found under
them (sub-packages included) is installed as ``cvarl.<folder>[.<sub>]``. Metadata lives in
pyproject.toml.
"""

from setuptools import find_packages, setup

FOLDERS = ("shared", "offboard", "onboard", "sim", "firmware_bridge")

packages: list[str] = []
package_dir: dict[str, str] = {}
for folder in FOLDERS:
    packages.append(f"cvarl.{folder}")
    package_dir[f"cvarl.{folder}"] = folder
    for sub in find_packages(where=folder):
        name = f"cvarl.{folder}.{sub}"
        packages.append(name)
        package_dir[name] = f"{folder}/{sub.replace('.', '/')}"

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={"cvarl.sim": ["*.toml"], "cvarl.offboard.experiments": ["*.json"]},
)
