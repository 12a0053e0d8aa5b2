graph [
  name "geant"
  distance_unit "km"
  node [
    id 0
    label "NL"
    lat 52.37403
    lon 4.88969
  ]
  node [
    id 1
    label "BE"
    lat 50.85045
    lon 4.34878
  ]
  node [
    id 2
    label "DK"
    lat 55.67594
    lon 12.56553
  ]
  node [
    id 3
    label "PL"
    lat 52.41667
    lon 16.96667
  ]
  node [
    id 4
    label "DE"
    lat 50.11667
    lon 8.68333
  ]
  node [
    id 5
    label "CZ"
    lat 50.08804
    lon 14.42076
  ]
  node [
    id 6
    label "LU"
    lat 49.61167
    lon 6.13
  ]
  node [
    id 7
    label "FR"
    lat 48.85341
    lon 2.3488
  ]
  node [
    id 8
    label "CH"
    lat 46.94809
    lon 7.44744
  ]
  node [
    id 9
    label "IT"
    lat 45.46427
    lon 9.18951
  ]
  node [
    id 10
    label "UA"
    lat 48.3794
    lon 31.1656
  ]
  node [
    id 11
    label "MD"
    lat 47.4116
    lon 28.3699
  ]
  node [
    id 12
    label "BG"
    lat 42.69751
    lon 23.32415
  ]
  node [
    id 13
    label "RO"
    lat 44.43225
    lon 26.10626
  ]
  node [
    id 14
    label "TR"
    lat 39.05901
    lon 34.91155
  ]
  node [
    id 15
    label "GR"
    lat 37.97945
    lon 23.71622
  ]
  node [
    id 16
    label "CY"
    lat 35.16667
    lon 33.36667
  ]
  node [
    id 17
    label "IL"
    lat 31.5
    lon 34.75
  ]
  node [
    id 18
    label "MT"
    lat 35.90917
    lon 14.42556
  ]
  node [
    id 19
    label "BY"
    lat 53.7098
    lon 27.9534
  ]
  node [
    id 20
    label "MK"
    lat 42.0
    lon 21.43333
  ]
  node [
    id 21
    label "ME"
    lat 42.44111
    lon 19.26361
  ]
  node [
    id 22
    label "HU"
    lat 47.49801
    lon 19.03991
  ]
  node [
    id 23
    label "SK"
    lat 48.14816
    lon 17.10674
  ]
  node [
    id 24
    label "PT"
    lat 38.71667
    lon -9.13333
  ]
  node [
    id 25
    label "ES"
    lat 40.4165
    lon -3.70256
  ]
  node [
    id 26
    label "RS"
    lat 44.80401
    lon 20.46513
  ]
  node [
    id 27
    label "HR"
    lat 45.81444
    lon 15.97798
  ]
  node [
    id 28
    label "SL"
    lat 46.05108
    lon 14.50513
  ]
  node [
    id 29
    label "AT"
    lat 48.20849
    lon 16.37208
  ]
  node [
    id 30
    label "LT"
    lat 54.9
    lon 23.9
  ]
  node [
    id 31
    label "RU"
    lat 55.75222
    lon 37.61556
  ]
  node [
    id 32
    label "IS"
    lat 64.13548
    lon -21.89541
  ]
  node [
    id 33
    label "IE"
    lat 53.34399
    lon -6.26719
  ]
  node [
    id 34
    label "UK"
    lat 51.50853
    lon -0.12574
  ]
  node [
    id 35
    label "NO"
    lat 62.0
    lon 10.0
  ]
  node [
    id 36
    label "SE"
    lat 59.33258
    lon 18.0649
  ]
  node [
    id 37
    label "FI"
    lat 60.45148
    lon 22.26869
  ]
  node [
    id 38
    label "EE"
    lat 59.43696
    lon 24.75353
  ]
  node [
    id 39
    label "LV"
    lat 56.946
    lon 24.10589
  ]
  edge [
    source 0
    target 1
    distance 179.32598576708145
  ]
  edge [
    source 0
    target 2
    distance 923.3283011552757
  ]
  edge [
    source 0
    target 4
    distance 488.11815972118796
  ]
  edge [
    source 0
    target 34
    distance 562.878102261553
  ]
  edge [
    source 0
    target 30
    distance 2120.9001112398582
  ]
  edge [
    source 1
    target 33
    distance 1206.162441719578
  ]
  edge [
    source 2
    target 32
    distance 3922.267951099039
  ]
  edge [
    source 2
    target 35
    distance 746.4478692255708
  ]
  edge [
    source 2
    target 4
    distance 744.50177773082
  ]
  edge [
    source 2
    target 38
    distance 1405.9658170444022
  ]
  edge [
    source 2
    target 36
    distance 724.1228605813056
  ]
  edge [
    source 2
    target 31
    distance 2775.192341131577
  ]
  edge [
    source 3
    target 10
    distance 1625.0004984731004
  ]
  edge [
    source 3
    target 19
    distance 1223.883834642013
  ]
  edge [
    source 3
    target 4
    distance 949.7334328522467
  ]
  edge [
    source 3
    target 5
    distance 376.3808960627175
  ]
  edge [
    source 3
    target 30
    distance 810.0895626557102
  ]
  edge [
    source 4
    target 5
    distance 634.6803107676633
  ]
  edge [
    source 4
    target 6
    distance 287.8300524860265
  ]
  edge [
    source 4
    target 8
    distance 375.04507847481915
  ]
  edge [
    source 4
    target 16
    distance 3135.2058222351147
  ]
  edge [
    source 4
    target 17
    distance 3455.881170725865
  ]
  edge [
    source 4
    target 29
    distance 875.4676461493866
  ]
  edge [
    source 4
    target 31
    distance 3254.451144840306
  ]
  edge [
    source 5
    target 23
    distance 362.68818655213397
  ]
  edge [
    source 6
    target 7
    distance 426.51444028372026
  ]
  edge [
    source 7
    target 8
    distance 602.102271170958
  ]
  edge [
    source 7
    target 25
    distance 1152.7716506165455
  ]
  edge [
    source 7
    target 34
    distance 402.71878445334073
  ]
  edge [
    source 8
    target 9
    distance 252.65690705482768
  ]
  edge [
    source 8
    target 25
    distance 1430.6012008611224
  ]
  edge [
    source 9
    target 25
    distance 1531.6993098274625
  ]
  edge [
    source 9
    target 18
    distance 1191.1601347666535
  ]
  edge [
    source 9
    target 29
    distance 848.5573740458495
  ]
  edge [
    source 9
    target 15
    distance 1794.1662151839357
  ]
  edge [
    source 11
    target 13
    distance 387.25728075250765
  ]
  edge [
    source 12
    target 22
    distance 687.986874215336
  ]
  edge [
    source 12
    target 20
    distance 221.35875653078634
  ]
  edge [
    source 12
    target 13
    distance 354.63731595186334
  ]
  edge [
    source 12
    target 14
    distance 1331.957399795769
  ]
  edge [
    source 12
    target 15
    distance 483.7636509513421
  ]
  edge [
    source 13
    target 14
    distance 1103.5491555418946
  ]
  edge [
    source 13
    target 22
    distance 843.5354377402058
  ]
  edge [
    source 15
    target 29
    distance 1343.0136797578718
  ]
  edge [
    source 16
    target 34
    distance 4083.144703890609
  ]
  edge [
    source 17
    target 30
    distance 2562.1917052859303
  ]
  edge [
    source 21
    target 27
    distance 510.25099169159955
  ]
  edge [
    source 22
    target 26
    distance 323.43586247076826
  ]
  edge [
    source 22
    target 27
    distance 383.1362248908658
  ]
  edge [
    source 22
    target 23
    distance 224.76149342152937
  ]
  edge [
    source 23
    target 29
    distance 81.55633274476625
  ]
  edge [
    source 24
    target 25
    distance 629.3124988360909
  ]
  edge [
    source 24
    target 34
    distance 1732.7850475312403
  ]
  edge [
    source 27
    target 28
    distance 164.9432131181301
  ]
  edge [
    source 28
    target 29
    distance 310.30044929373497
  ]
  edge [
    source 30
    target 39
    distance 209.42265112623548
  ]
  edge [
    source 32
    target 34
    distance 2770.9900551148694
  ]
  edge [
    source 33
    target 34
    distance 709.0660666930014
  ]
  edge [
    source 35
    target 36
    distance 937.5896728534278
  ]
  edge [
    source 36
    target 37
    distance 479.852379679257
  ]
  edge [
    source 38
    target 39
    distance 262.59365320282353
  ]
]
