"""Parameter files read without ROS: the overlay rules the nodes and the emulator rely on."""
from eha_control.config import load_params


def test_overlay_wildcard_reaches_every_section_and_node_sections_win(tmp_path):
    f = tmp_path / "overlay.yaml"
    f.write_text("/**:\n  ros__parameters:\n    cpu_dma_latency: -1\n    nice: 3\n"
                 "controller_node:\n  ros__parameters:\n    nice: 5\n")
    p = load_params(f)
    # can_bridge_node and rig_emulator are named by the defaults only: the wildcard reaches them too
    # (it did not, and an overlay meant to release the idle-state bound left two processes holding it)
    assert {name: v["cpu_dma_latency"] for name, v in p.items()} == dict.fromkeys(p, -1)
    assert {"can_bridge_node", "rig_emulator", "plant_node", "controller_node"} <= set(p)
    assert p["controller_node"]["nice"] == 5 and p["dob_node"]["nice"] == 3 and p["rig_emulator"]["nice"] == 3
    assert p["controller_node"]["K1"] == load_params()["controller_node"]["K1"]  # the rest from the defaults
