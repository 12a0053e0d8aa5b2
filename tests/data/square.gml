graph [
  name "square"
  distance_unit "km"
  node [ id 0 label "A" ]
  node [ id 1 label "B" ]
  node [ id 2 label "C" ]
  node [ id 3 label "D" ]
  edge [ source 0 target 1 distance 100.0 ]
  edge [ source 1 target 2 distance 250.0 ]
  edge [ source 2 target 3 distance 400.0 ]
  edge [ source 3 target 0 distance 150.0 ]
  edge [ source 0 target 2 distance 900.0 ]
]
