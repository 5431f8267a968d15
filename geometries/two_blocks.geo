// Two unit blocks sharing the face x = 1 (built-in kernel): a multi-volume model.
// Volume 1 is [0,1]x[0,1]x[0,1], volume 2 is [1,2]x[0,1]x[0,1].
lc = 0.1;
Point(1) = {0, 0, 0, lc}; Point(2) = {1, 0, 0, lc}; Point(3) = {2, 0, 0, lc};
Point(4) = {2, 1, 0, lc}; Point(5) = {1, 1, 0, lc}; Point(6) = {0, 1, 0, lc};
Line(1) = {1, 2}; Line(2) = {2, 5}; Line(3) = {5, 6}; Line(4) = {6, 1};
Line(5) = {2, 3}; Line(6) = {3, 4}; Line(7) = {4, 5};
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
Curve Loop(2) = {5, 6, 7, -2}; Plane Surface(2) = {2};
left[] = Extrude {0, 0, 1} { Surface{1}; };
right[] = Extrude {0, 0, 1} { Surface{2}; };
Physical Volume("left", 1) = {left[1]};
Physical Volume("right", 2) = {right[1]};
