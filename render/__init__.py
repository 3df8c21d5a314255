"""Pictures of faces and curves: the software rasteriser, blendshape meshes, PNG/GIF, GLB and OBJ
sequences, report plots. Imported by evaluation and commands only."""
