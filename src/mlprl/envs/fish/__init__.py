"""The 3-D swimming fish task (FishGym's cruising task): env, ladders, target sets, rendering."""
