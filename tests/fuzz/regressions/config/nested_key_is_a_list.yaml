aoi: {[x]: 1}
