"""Interactive control (cio-play): a trained policy steered toward a goal that moves while
the character runs — live in MuJoCo's viewer (`viewer.py`) or along a scripted path
(`scripted.py`), both through the one step function of `player.py`."""
