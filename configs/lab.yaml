# yaml-language-server: $schema=../octosplat.schema.json
# The laboratory setup: four synthetic plants 0.5 m apart bearing bell peppers and limes.
# Runs embedded on the simulated lab; for the real lab set `scene` and `transport` to the live
# robot and `segmenter` to your model.
extends: base.yaml

scene:
  type: lab
  replica: 1

segmenter:
  type: color                # colour-threshold segmentation of the RGB image
# Your own exported segmentation model instead (pip install 'octosplat-segmenters[onnx]'):
# segmenter:
#   type: onnx
#   model_path: /opt/octosplat/models/segmenter.onnx   # a local file, [1, 3, h, w] in, [1, C, h, w] out
#   class_map: {1: fruit, 2: leaf}                     # model class -> fruit / leaf; the rest background
#   input_size: [512, 512]                             # null: the model's fixed size
#   providers: auto                                    # TensorRT, CUDA, then CPU where available

output:
  dir: runs/lab
