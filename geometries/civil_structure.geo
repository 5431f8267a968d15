// Civil structure (OpenCASCADE): a two-storey frame of 3 x 3 square columns and two floor
// slabs, with many right angles, after the example of Lohner & Onate (2004). Units are metres.
// Plan 4.0 x 4.0; columns 0.6 x 0.6 at x, y in {0, 1.7, 3.4} (outer faces flush with the slab
// edges); storey height 2.0; slabs 0.5 thick on top of each storey.
SetFactory("OpenCASCADE");
k = 0;
For i In {0:2}
  For j In {0:2}
    k += 1;
    Box(k) = {1.7 * i, 1.7 * j, 0, 0.6, 0.6, 2.0};
    k += 1;
    Box(k) = {1.7 * i, 1.7 * j, 2.5, 0.6, 0.6, 2.0};
  EndFor
EndFor
Box(k + 1) = {0, 0, 2.0, 4.0, 4.0, 0.5};
Box(k + 2) = {0, 0, 4.5, 4.0, 4.0, 0.5};
BooleanUnion(100) = { Volume{1}; Delete; }{ Volume{2:k + 2}; Delete; };
Physical Volume("structure", 1) = {100};
