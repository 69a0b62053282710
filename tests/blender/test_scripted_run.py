"""A scripted background run (`blender -b --python script.py`, here the bpy module running a
script file): the script is not written to be re-imported, yet the operators' jobs start
worker processes, which must not re-run it."""
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("bpy")


@pytest.mark.slow
def test_reconstruct_with_worker_processes_from_a_script_file(tmp_path):
    from chutescope.core.synth.uplook import make_uplook_take

    make_uplook_take(tmp_path / "take", width=320, height=200, n_frames=4, drops_per_camera=0)
    script = tmp_path / "scripted_run.py"
    script.write_text(textwrap.dedent(f"""
        # no `if __name__ == "__main__":` guard, like a user's script for blender -b --python
        import bpy
        import chutescope
        print("SCRIPT RUN")
        bpy.ops.wm.read_homefile(use_empty=True)
        chutescope.register()
        bpy.ops.chutescope.import_take(filepath={str(tmp_path / "take" / "take.toml")!r}, footage=False)
        state = bpy.context.scene.chutescope_reconstruction
        state.workers = 2
        bpy.ops.chutescope.reconstruct()
        print("STATUS", state.status, "|", state.message)
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("SCRIPT RUN") == 1   # the workers did not run the script again
    assert "STATUS done | 4 frames reconstructed" in out.stdout, out.stdout[-2000:]
