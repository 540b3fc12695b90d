adjustment_0.adj_param_0.center:  0
adjustment_0.adj_param_0.description:  intrack_offset
adjustment_0.adj_param_0.lock_flag:  0
adjustment_0.adj_param_0.parameter:  0
adjustment_0.adj_param_0.sigma:  50
adjustment_0.adj_param_0.units:  pixel
adjustment_0.adj_param_1.center:  0
adjustment_0.adj_param_1.description:  crtrack_offset
adjustment_0.adj_param_1.lock_flag:  0
adjustment_0.adj_param_1.parameter:  0
adjustment_0.adj_param_1.sigma:  50
adjustment_0.adj_param_1.units:  pixel
adjustment_0.adj_param_2.center:  0
adjustment_0.adj_param_2.description:  intrack_scale
adjustment_0.adj_param_2.lock_flag:  0
adjustment_0.adj_param_2.parameter:  0
adjustment_0.adj_param_2.sigma:  50
adjustment_0.adj_param_2.units:  unknown
adjustment_0.adj_param_3.center:  0
adjustment_0.adj_param_3.description:  crtrack_scale
adjustment_0.adj_param_3.lock_flag:  0
adjustment_0.adj_param_3.parameter:  0
adjustment_0.adj_param_3.sigma:  50
adjustment_0.adj_param_3.units:  unknown
adjustment_0.adj_param_4.center:  0
adjustment_0.adj_param_4.description:  map_rotation
adjustment_0.adj_param_4.lock_flag:  0
adjustment_0.adj_param_4.parameter:  0
adjustment_0.adj_param_4.sigma:  0.1
adjustment_0.adj_param_4.units:  degrees
adjustment_0.description:  Initial adjustment
adjustment_0.dirty_flag:  0
adjustment_0.number_of_params:  5
bias_error:  0
ce90_absolute:  0
ce90_relative:  0
current_adjustment:  0
height_off:  670
height_scale:  630
image_id:  PRG_FC_178609-001
lat_off:  43.6772638723064
lat_scale:  0.059094070033936
line_den_coeff_00:  1
line_den_coeff_01:  0.00153702966600767
line_den_coeff_02:  -0.000850255148536953
line_den_coeff_03:  -3.31305939685797e-05
line_den_coeff_04:  -9.55977505058452e-05
line_den_coeff_05:  -3.45865692724229e-07
line_den_coeff_06:  2.87774922284592e-05
line_den_coeff_07:  -9.71752015557712e-05
line_den_coeff_08:  0.000393303600277223
line_den_coeff_09:  -0.000150584568710015
line_den_coeff_10:  1.1205565753101e-08
line_den_coeff_11:  -4.19615731849281e-07
line_den_coeff_12:  -2.91756165031344e-06
line_den_coeff_13:  -4.08302077735705e-07
line_den_coeff_14:  2.71755153784986e-06
line_den_coeff_15:  -2.06604788106092e-06
line_den_coeff_16:  -6.59870613549866e-08
line_den_coeff_17:  4.48992839909244e-08
line_den_coeff_18:  -8.21670158409646e-07
line_den_coeff_19:  6.70815592387116e-09
line_num_coeff_00:  -0.00185020904067451
line_num_coeff_01:  0.0698104447407509
line_num_coeff_02:  -1.09235324117618
line_num_coeff_03:  -0.021814249276077
line_num_coeff_04:  0.00121171425410876
line_num_coeff_05:  2.76638772076096e-05
line_num_coeff_06:  8.0980462299178e-06
line_num_coeff_07:  -0.00119093530484733
line_num_coeff_08:  0.00114897060816587
line_num_coeff_09:  2.24620568639661e-06
line_num_coeff_10:  -3.60161922714853e-06
line_num_coeff_11:  -5.5151765856299e-06
line_num_coeff_12:  -7.83514754712989e-05
line_num_coeff_13:  -1.05772130483304e-05
line_num_coeff_14:  0.000111691142895374
line_num_coeff_15:  0.000548333220077419
line_num_coeff_16:  0.000164910424389974
line_num_coeff_17:  2.26464059524339e-06
line_num_coeff_18:  1.78029600933359e-05
line_num_coeff_19:  3.28894996895612e-06
line_off:  11469.5
line_scale:  11469.5
ll_lat:  43.6193834970131
ll_lon:  7.04660331073869
long_off:  7.17744850367561
long_scale:  0.132212619668901
lr_lat:  43.6265547675538
lr_lon:  7.30793264761157
meters_per_pixel_x:  0.527609175733302
meters_per_pixel_y:  0.524188323401652
number_lines:  22940
number_of_adjustments:  1
number_samples:  1e300
polynomial_format:  B
rand_error:  0
rect:  0 0 39999 22939
ref_point_hgt:  670
ref_point_lat:  43.677147539243
ref_point_line:  11469.5
ref_point_lon:  7.17696252429212
ref_point_samp:  19999.5
samp_den_coeff_00:  1
samp_den_coeff_01:  -0.000362013732739162
samp_den_coeff_02:  0.000161936463848829
samp_den_coeff_03:  -0.000503790573335675
samp_den_coeff_04:  -1.96459240941631e-05
samp_den_coeff_05:  1.21810025788615e-06
samp_den_coeff_06:  -1.46361989236423e-06
samp_den_coeff_07:  7.55579559413767e-06
samp_den_coeff_08:  -1.58450537412824e-05
samp_den_coeff_09:  -1.12284475568369e-06
samp_den_coeff_10:  -1.2839719516335e-08
samp_den_coeff_11:  -7.61965838022596e-08
samp_den_coeff_12:  2.24057677786235e-07
samp_den_coeff_13:  9.24695826346757e-11
samp_den_coeff_14:  1.77152806817512e-07
samp_den_coeff_15:  7.08760218732476e-07
samp_den_coeff_16:  1.07574931499556e-10
samp_den_coeff_17:  -2.53815234783449e-09
samp_den_coeff_18:  5.83684624878976e-08
samp_den_coeff_19:  5.92090135139572e-10
samp_num_coeff_00:  0.00374321456500487
samp_num_coeff_01:  1.01161201549305
samp_num_coeff_02:  -0.000108650176255135
samp_num_coeff_03:  0.0113280713091793
samp_num_coeff_04:  -0.000158400348205981
samp_num_coeff_05:  0.000456165294729941
samp_num_coeff_06:  -0.000124246258872532
samp_num_coeff_07:  -0.00339052319644368
samp_num_coeff_08:  0.00049260287439426
samp_num_coeff_09:  1.39382163458586e-06
samp_num_coeff_10:  1.52184293078925e-06
samp_num_coeff_11:  2.69142726729643e-06
samp_num_coeff_12:  1.25282679825342e-05
samp_num_coeff_13:  -7.43627570471524e-07
samp_num_coeff_14:  1.25591796202999e-05
samp_num_coeff_15:  -0.000192693282645298
samp_num_coeff_16:  -3.13481994353245e-07
samp_num_coeff_17:  -2.93387312507297e-06
samp_num_coeff_18:  -1.2042569869777e-05
samp_num_coeff_19:  -1.08970866389161e-08
samp_off:  19999.5
samp_scale:  19999.5
sensor:  PHR 1B
support_data.across_track_incidence_angle:  """-10.622257744262 -10.7336736731665 -10.8391605227298 """
support_data.along_track_incidence_angle:  """12.2019077674775 12.1721770387395 12.1582945616004 """
support_data.azimuth_angle:  """164.876678993357 164.864906643809 164.850969641898 """
support_data.band_name_list:  """P """
support_data.elevation_angle:  """43.2311658038864 43.2776505462409 43.3318702225849 """
support_data.image_date:  2017-09-28T10:38:39.3Z
support_data.image_id:  PRG_FC_178609-001
support_data.image_size:  40000 22940
support_data.incident_angle:  """15.9733665174185 16.0218227831323 16.0786257257891 """
support_data.instrument:  PHR
support_data.instrument_index:  1B
support_data.line_period:  0.0735
support_data.ll_ground_point:  43.6203285023185 7.04766359408623 0 WGE
support_data.lr_ground_point:  43.6277597432831 7.30954359483715 0 WGE
support_data.number_bands:  1
support_data.number_of_across_track_incidence_angle:  3
support_data.number_of_along_track_incidence_angle:  3
support_data.number_of_azimuth_angle:  3
support_data.number_of_elevation_angle:  3
support_data.number_of_incident_angle:  3
support_data.number_of_scene_orientation:  3
support_data.number_of_viewing_angle:  3
support_data.physical_bias:  """0 """
support_data.physical_gain:  """12.19 """
support_data.processing_level:  SENSOR
support_data.production_date:  2018-07-19T07:06:49.981
support_data.reference_ground_point:  43.6778290963677 7.17822216135121 0 WGE
support_data.reference_image_point:  20000 11470
support_data.scene_orientation:  """179.968085176572 179.991712996186 180.132949892549 """
support_data.sensorID:  PHR 1B
support_data.solar_irradiance:  """1548 """
support_data.swath_first_col:  1
support_data.swath_last_col:  40000
support_data.time_range_end:  2017-09-28T10:38:41.0110000Z
support_data.time_range_start:  2017-09-28T10:38:39.3240000Z
support_data.type:  ossimPleiadesDimapSupportData
support_data.ul_ground_point:  43.7270116788354 7.04621161950204 0 WGE
support_data.ur_ground_point:  43.7362164610338 7.30946983697943 0 WGE
support_data.viewing_angle:  """14.2179061388879 14.262036818519 14.3137596228903 """
type:  ossimPleiadesModel
ul_lat:  43.7273680686242
ul_lon:  7.04659900896878
ur_lat:  43.7351267118749
ur_lon:  7.30805293894884
