"""Reading the roof from the image: its true height field, the roof network and what it predicts.

- ``truth``: the true roof height and downhill direction per letterboxed pixel, rasterised from a mesh;
- ``unet``: the roof network (image, optionally a mask, in; building mask, downhill direction and
  relative roof height per pixel out);
- ``train``: training the roof network on a prepared dataset (``python -m engine train-roof``);
- ``segment``: the automatic mask (``python -m engine segment``).
"""
