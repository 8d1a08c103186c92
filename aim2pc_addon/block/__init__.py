"""Import City Block: every footprint over a georeferenced orthophoto, at its true size and place."""
