fusion: {method: adaptive}
#set fusion.gamma=0.3
#set aoi.lonlat=[2.1, 48.8, 2.2, 48.9]
#set images=[x.tif, y.tif, z.tif]
#set progress=false
#set pairs.ranking=""
#set band=0
#set nokey=1
