"""Write the demo vane mesh (imgpipe.sim.vane, default parameters) as a binary STL, mm.

    python scripts/make_vane.py            # -> calibration/part_1/vane.stl

Deterministic: the same parameters give the same bytes. Edit PARAMS to change the part.
"""

from pathlib import Path

from imgpipe.imageio import atomic_write_bytes
from imgpipe.sim.vane import VaneParams, make_vane

PARAMS = VaneParams()
OUT = Path(__file__).resolve().parent.parent / "calibration" / "part_1" / "vane.stl"

if __name__ == "__main__":
    mesh = make_vane(PARAMS)
    data = mesh.export(file_type="stl")
    atomic_write_bytes(OUT, data)
    print(f"{OUT}: {len(mesh.faces)} triangles, {len(data) / 1e6:.1f} MB, watertight {mesh.is_watertight}, "
          f"bounds {mesh.bounds.round(1).tolist()} mm")
