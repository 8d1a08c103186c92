"""Reading the roof from the image: its true height field, the roof network and what it predicts.

- ``truth``: the true roof height and downhill direction per letterboxed pixel, rasterised from a mesh;
- ``unet``: the roof network (image, optionally a mask, in; building mask, downhill direction and
  relative roof height per pixel out);
- ``field``: turning the network's direction field into planar roof faces, and a height field into a
  building cloud (ground, walls up to the roof at the outline, roof);
- ``train``: training the roof network on a prepared dataset (``python -m engine train-roof``);
- ``segment``: the automatic mask (``python -m engine segment``).
"""
